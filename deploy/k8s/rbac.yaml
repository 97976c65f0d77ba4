# The orchestrator's identity: it creates, watches, scales and deletes the objects of the
# jobs it runs, in its own namespace only.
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
  - apiGroups: [""]
    resources: [services, configmaps, pods]
    verbs: [get, list, watch, create, update, patch, delete, deletecollection]
  - apiGroups: [""]
    resources: [pods/log]
    verbs: [get]
  - apiGroups: [apps]
    resources: [deployments, statefulsets]
    verbs: [get, list, watch, create, update, patch, delete, deletecollection]
  - apiGroups: [batch]
    resources: [jobs]
    verbs: [get, list, watch, create, update, patch, delete, deletecollection]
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
