# Replay: one pod with a persistent volume for its append-only chunk log, so that an
# acknowledged chunk survives a restarted pod. The claim is deleted with the StatefulSet.
apiVersion: apps/v1
kind: StatefulSet
metadata:
  name: hrl-${JOB}-replay
  namespace: ${NAMESPACE}
  labels:
    app.kubernetes.io/part-of: hrl
    hrl.dev/job: ${JOB}
    hrl.dev/component: replay
spec:
  replicas: 1
  serviceName: hrl-${JOB}-replay
  persistentVolumeClaimRetentionPolicy:
    whenDeleted: Delete
    whenScaled: Retain
  selector:
    matchLabels:
      hrl.dev/job: ${JOB}
      hrl.dev/component: replay
  template:
    metadata:
      labels:
        app.kubernetes.io/part-of: hrl
        hrl.dev/job: ${JOB}
        hrl.dev/component: replay
    spec:
      # Least privilege: the image's non-root user (uid 10001; volumes become writable by
      # its group), the runtime's default seccomp profile.
      securityContext:
        runAsNonRoot: true
        runAsUser: 10001
        runAsGroup: 10001
        fsGroup: 10001
        seccompProfile:
          type: RuntimeDefault
      # The job's processes never call the Kubernetes API: no service account token.
      automountServiceAccountToken: false
      containers:
        - name: replay
          image: "${IMAGE}"
          imagePullPolicy: ${IMAGE_PULL_POLICY}
          # No privilege escalation, no capabilities, a read-only root file system (scratch
          # space is the /tmp emptyDir).
          securityContext:
            allowPrivilegeEscalation: false
            readOnlyRootFilesystem: true
            capabilities:
              drop: [ALL]
          resources:
            requests:
              cpu: "${CPU_REQUEST}"
              memory: "${MEMORY_REQUEST}"
            limits:
              cpu: "${CPU_LIMIT}"
              memory: "${MEMORY_LIMIT}"
          command: [hrl-replay, --config, /etc/hrl/replay.toml, --log-format, json]
          # The job's data-plane credential (hrl_proto::credential), from the job's Secret.
          env:
            - name: HRL_JOB_KEY
              valueFrom:
                secretKeyRef:
                  name: ${CREDENTIALS_SECRET}
                  key: job-key
          ports:
            - name: grpc
              containerPort: 50051
          readinessProbe:
            tcpSocket:
              port: grpc
            periodSeconds: 5
          volumeMounts:
            - name: tmp
              mountPath: /tmp
            - name: config
              mountPath: /etc/hrl
              readOnly: true
            - name: replay-log
              mountPath: /var/lib/hrl-replay
            # The job's TLS certificate, key and CA (from its Secret; used when the config's
            # [server.tls] / [params.tls] names them, `[kubernetes] tls`, on by default).
            - name: tls
              mountPath: /etc/hrl-tls
              readOnly: true
      volumes:
        - name: tls
          secret:
            secretName: ${CREDENTIALS_SECRET}
            defaultMode: 288   # 0440: owner and the pod's fsGroup read
            items:
              - key: tls-ca.pem
                path: ca.pem
              - key: tls-cert.pem
                path: cert.pem
              - key: tls-key.pem
                path: key.pem
        - name: config
          configMap:
            name: ${CONFIG_MAP}
        - name: tmp
          emptyDir: {}
  volumeClaimTemplates:
    - metadata:
        name: replay-log
        labels:
          app.kubernetes.io/part-of: hrl
          hrl.dev/job: ${JOB}
          hrl.dev/component: replay
      spec:
        accessModes: [ReadWriteOnce]
        resources:
          requests:
            storage: "${REPLAY_STORAGE}"
