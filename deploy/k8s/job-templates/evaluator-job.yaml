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
      # The image runs as uid 10001; volumes become writable by its group.
      securityContext:
        fsGroup: 10001
      restartPolicy: Never
      containers:
        - name: evaluator
          image: "${IMAGE}"
          imagePullPolicy: ${IMAGE_PULL_POLICY}
          command: [hrl-eval, --config, /etc/hrl/eval.toml, --log-format, json]
          env:
            - name: MUJOCO_GL
              value: egl
          volumeMounts:
            - name: config
              mountPath: /etc/hrl
              readOnly: true
            - name: data
              mountPath: "${DATA_DIR}"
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
