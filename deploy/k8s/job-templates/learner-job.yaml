# The learner: the job succeeds when it exits 0 (after max_updates). Its run_dir
# (checkpoints, metrics.jsonl) is on the orchestrator's data volume, at the same path as in
# the orchestrator's pod.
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
      # The image runs as uid 10001; volumes become writable by its group.
      securityContext:
        fsGroup: 10001
      restartPolicy: Never
      containers:
        - name: learner
          image: "${IMAGE}"
          imagePullPolicy: ${IMAGE_PULL_POLICY}
          command: [hrl-learner, --config, /etc/hrl/learner.toml, --log-format, json]
          ports:
            - name: grpc
              containerPort: 50061
          readinessProbe:
            tcpSocket:
              port: grpc
            periodSeconds: 5
          volumeMounts:
            - name: config
              mountPath: /etc/hrl
              readOnly: true
            - name: data
              mountPath: "${DATA_DIR}"
      volumes:
        - name: config
          configMap:
            name: ${CONFIG_MAP}
        - name: data
          persistentVolumeClaim:
            claimName: ${DATA_CLAIM}
