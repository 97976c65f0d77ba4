# Who may open connections to this job's pods: its own pods, nothing else. Actors reach
# replay (Insert, LastSequence) and the learner (WatchParams), the learner reaches replay
# (Sample); other jobs, the orchestrator and everything else in the cluster are refused.
# (Egress is not restricted: DNS and the image registry stay reachable.) Enforced by the
# cluster's network plugin; on one without NetworkPolicy support it is accepted and does
# nothing.
apiVersion: networking.k8s.io/v1
kind: NetworkPolicy
metadata:
  name: hrl-${JOB}-ingress
  namespace: ${NAMESPACE}
  labels:
    app.kubernetes.io/part-of: hrl
    hrl.dev/job: ${JOB}
    hrl.dev/component: network-policy
spec:
  podSelector:
    matchLabels:
      app.kubernetes.io/part-of: hrl
      hrl.dev/job: ${JOB}
  policyTypes: [Ingress]
  ingress:
    - from:
        - podSelector:
            matchLabels:
              app.kubernetes.io/part-of: hrl
              hrl.dev/job: ${JOB}
