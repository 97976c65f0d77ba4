# An Evaluate job's evaluator: the checkpoint's agent on every entry of the eval suite. It
# prints one `hrl-eval result <json>` line per episode; the orchestrator reads them from the
# pod's log once the Job succeeded.
apiVersion: batch/v1
kind: Job
metadata:
  name: hrl-${JOB}-evaluator
  namespace: ${NAMESPACE}
  labels:
    app.kubernetes.io/part-of: hrl
    hrl.dev/job: ${JOB}
    hrl.dev/component: evaluator
spec:
  backoffLimit: ${BACKOFF_LIMIT}
  template:
    metadata:
      labels:
        app.kubernetes.io/part-of: hrl
        hrl.dev/job: ${JOB}
        hrl.dev/component: evaluator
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
        - name: evaluator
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
          command: [hrl-eval, --config, /etc/hrl/eval.toml, --log-format, json]
          env:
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
            # Only the checkpoint's directory of the data volume, read-only.
            - name: data
              mountPath: "${CHECKPOINT_DIR}"
              subPath: "${CHECKPOINT_SUBPATH}"
              readOnly: true
            - name: output
              mountPath: /var/lib/hrl-eval
      volumes:
        - name: config
          configMap:
            name: ${CONFIG_MAP}
        - name: data
          persistentVolumeClaim:
            claimName: ${DATA_CLAIM}
        - name: output
          emptyDir: {}
        - name: tmp
          emptyDir: {}
