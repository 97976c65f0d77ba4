# The actors: ScaleJob patches replicas. They stream chunks to replay and follow the
# learner's parameters over gRPC, so they may run on any node.
apiVersion: apps/v1
kind: Deployment
metadata:
  name: hrl-${JOB}-actor
  namespace: ${NAMESPACE}
  labels:
    app.kubernetes.io/part-of: hrl
    hrl.dev/job: ${JOB}
    hrl.dev/component: actor
spec:
  replicas: ${ACTORS}
  selector:
    matchLabels:
      hrl.dev/job: ${JOB}
      hrl.dev/component: actor
  template:
    metadata:
      labels:
        app.kubernetes.io/part-of: hrl
        hrl.dev/job: ${JOB}
        hrl.dev/component: actor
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
        - name: actor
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
          # The pods of a Deployment share one config (actor_id = 0) and the job's shared
          # actor token: each pod registers with replay at start, which assigns it an actor
          # id (above every id it has assigned or holds chunks from) and a token bound to
          # it; its env seeds follow from that id. A restarted container registers again and
          # continues as a new actor.
          command: [hrl-actor, --config, /etc/hrl/actor.toml, --log-format, json]
          env:
            # The job's data-plane credential (hrl_proto::credential), from the job's Secret.
            - name: HRL_JOB_TOKEN
              valueFrom:
                secretKeyRef:
                  name: ${CREDENTIALS_SECRET}
                  key: actor-token
            - name: MUJOCO_GL
              value: egl
            # The root file system is read-only: caches that libraries write under $HOME go
            # to the /tmp emptyDir.
            - name: HOME
              value: /tmp
          volumeMounts:
            - name: tmp
              mountPath: /tmp
            - name: config
              mountPath: /etc/hrl
              readOnly: true
            - name: run
              mountPath: /var/lib/hrl-actor
            # The job's CA only (never the servers' key): the actor trusts replay's and the
            # learner's certificates by it when `[kubernetes] tls` is on (the default).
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
        - name: config
          configMap:
            name: ${CONFIG_MAP}
        - name: run
          emptyDir: {}
        - name: tmp
          emptyDir: {}
