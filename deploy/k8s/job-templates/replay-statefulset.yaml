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
      # The image runs as uid 10001; volumes become writable by its group.
      securityContext:
        fsGroup: 10001
      containers:
        - name: replay
          image: "${IMAGE}"
          imagePullPolicy: ${IMAGE_PULL_POLICY}
          command: [hrl-replay, --config, /etc/hrl/replay.toml, --log-format, json]
          ports:
            - name: grpc
              containerPort: 50051
          readinessProbe:
            tcpSocket:
              port: grpc
            periodSeconds: 5
          volumeMounts:
            - name: config
              mountPath: /etc/hrl
              readOnly: true
            - name: replay-log
              mountPath: /var/lib/hrl-replay
      volumes:
        - name: config
          configMap:
            name: ${CONFIG_MAP}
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
