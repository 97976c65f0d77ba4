# The learner: the job succeeds when it exits 0 (after max_updates). Its run_dir
# (checkpoints, metrics.jsonl) is on the orchestrator's data volume, at the same path as in
# the orchestrator's pod; it mounts that directory alone (a subPath), and a FineTune's
# checkpoint directory read-only beside it (added by the launcher).
apiVersion: batch/v1
kind: Job
metadata:
  name: hrl-${JOB}-learner
  namespace: ${NAMESPACE}
  labels:
    app.kubernetes.io/part-of: hrl
    hrl.dev/job: ${JOB}
    hrl.dev/component: learner
spec:
  backoffLimit: ${BACKOFF_LIMIT}
  template:
    metadata:
      labels:
        app.kubernetes.io/part-of: hrl
        hrl.dev/job: ${JOB}
        hrl.dev/component: learner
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
      restartPolicy: Never
      containers:
        - name: learner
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
          command: [hrl-learner, --config, /etc/hrl/learner.toml, --log-format, json]
          # The job's data-plane credential (hrl_proto::credential), from the job's Secret.
          env:
            - name: HRL_JOB_KEY
              valueFrom:
                secretKeyRef:
                  name: ${CREDENTIALS_SECRET}
                  key: job-key
          ports:
            - name: grpc
              containerPort: 50061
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
            # Only this job's run dir of the data volume, at the path its config names.
            - name: data
              mountPath: "${RUN_DIR}"
              subPath: "${RUN_SUBPATH}"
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
        - name: data
          persistentVolumeClaim:
            claimName: ${DATA_CLAIM}
        - name: tmp
          emptyDir: {}
