# The orchestrator's identity: it creates, watches, scales and deletes the objects of the
# jobs it runs, in its own namespace only, with the verbs it calls and no others.
apiVersion: v1
kind: ServiceAccount
metadata:
  name: hrl-orchestrator
---
apiVersion: rbac.authorization.k8s.io/v1
kind: Role
metadata:
  name: hrl-orchestrator
rules:
  # Exactly the calls orchestrator/src/launcher/kubernetes.rs makes (a test checks both
  # ways). No pod creation: a Role that may create pods may mount any Secret of the
  # namespace; pods come from the Job, StatefulSet and Deployment controllers.
  - apiGroups: [""]
    resources: [configmaps]
    verbs: [create, deletecollection]
  # Each job's credentials: created and deleted, never read back.
  - apiGroups: [""]
    resources: [secrets]
    verbs: [create, deletecollection]
  - apiGroups: [""]
    resources: [services]
    verbs: [create, list, delete]
  - apiGroups: [""]
    resources: [pods]
    verbs: [list]
  - apiGroups: [""]
    resources: [pods/log]
    verbs: [get]
  - apiGroups: [apps]
    resources: [statefulsets]
    verbs: [create, deletecollection]
  - apiGroups: [apps]
    resources: [deployments]
    verbs: [create, patch, deletecollection]
  - apiGroups: [batch]
    resources: [jobs]
    verbs: [create, get, deletecollection]
  - apiGroups: [networking.k8s.io]
    resources: [networkpolicies]
    verbs: [create, deletecollection]
---
apiVersion: rbac.authorization.k8s.io/v1
kind: RoleBinding
metadata:
  name: hrl-orchestrator
roleRef:
  apiGroup: rbac.authorization.k8s.io
  kind: Role
  name: hrl-orchestrator
subjects:
  - kind: ServiceAccount
    name: hrl-orchestrator
