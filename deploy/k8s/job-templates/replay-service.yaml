# Replay's gRPC front end (Replay, Health): actors insert chunks, the learner samples.
# Headless, as the StatefulSet's governing Service: the name resolves to the replay pod.
apiVersion: v1
kind: Service
metadata:
  name: hrl-${JOB}-replay
  namespace: ${NAMESPACE}
  labels:
    app.kubernetes.io/part-of: hrl
    hrl.dev/job: ${JOB}
    hrl.dev/component: replay
spec:
  clusterIP: None
  publishNotReadyAddresses: true
  selector:
    hrl.dev/job: ${JOB}
    hrl.dev/component: replay
  ports:
    - name: grpc
      port: 50051
      targetPort: grpc
