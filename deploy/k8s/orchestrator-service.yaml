# JobService and Health over gRPC. Inside the cluster: hrl-orchestrator.hrl:50070; from a
# workstation: `kubectl -n hrl port-forward svc/hrl-orchestrator 50070`.
apiVersion: v1
kind: Service
metadata:
  name: hrl-orchestrator
spec:
  selector:
    app.kubernetes.io/name: hrl-orchestrator
  ports:
    - name: grpc
      port: 50070
      targetPort: grpc
