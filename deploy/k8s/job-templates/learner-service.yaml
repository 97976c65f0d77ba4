# The learner's gRPC server: Params.WatchParams (actors on any node follow the latest
# parameters) and Health.
apiVersion: v1
kind: Service
metadata:
  name: hrl-${JOB}-learner
  namespace: ${NAMESPACE}
  labels:
    app.kubernetes.io/part-of: hrl
    hrl.dev/job: ${JOB}
    hrl.dev/component: learner
spec:
  selector:
    hrl.dev/job: ${JOB}
    hrl.dev/component: learner
  ports:
    - name: grpc
      port: 50061
      targetPort: grpc
