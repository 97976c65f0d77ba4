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
      # The image runs as uid 10001; volumes become writable by its group.
      securityContext:
        fsGroup: 10001
      containers:
        - name: actor
          image: "${IMAGE}"
          imagePullPolicy: ${IMAGE_PULL_POLICY}
          # The pods of a Deployment share one config, but replay keys chunks by actor_id:
          # each pod takes its own, 1 + the CRC of its pod name (a restarted container keeps
          # it, a new pod gets a new one; its env seeds follow from it).
          command: [/bin/sh, -c]
          args:
            - >-
              id=$(printf %s "$POD_NAME" | cksum | cut -d ' ' -f 1) &&
              sed "s/^actor_id = .*/actor_id = $((id + 1))/" /etc/hrl/actor.toml > /tmp/actor.toml &&
              exec hrl-actor --config /tmp/actor.toml --log-format json
          env:
            - name: POD_NAME
              valueFrom:
                fieldRef:
                  fieldPath: metadata.name
            - name: MUJOCO_GL
              value: egl
          volumeMounts:
            - name: config
              mountPath: /etc/hrl
              readOnly: true
            - name: run
              mountPath: /var/lib/hrl-actor
      volumes:
        - name: config
          configMap:
            name: ${CONFIG_MAP}
        - name: run
          emptyDir: {}
