# The hrl control plane: `kubectl apply -k deploy/k8s` (see deploy/README.md).
#
# The orchestrator creates every job's objects itself (launcher = "kubernetes"), from the
# templates in job-templates/, which are compiled into the binary; they are not resources
# of this kustomization.
apiVersion: kustomize.config.k8s.io/v1beta1
kind: Kustomization
namespace: hrl
labels:
  - pairs:
      app.kubernetes.io/part-of: hrl
    includeSelectors: false
resources:
  - namespace.yaml
  - rbac.yaml
  - data-pvc.yaml
  - orchestrator-deployment.yaml
  - orchestrator-service.yaml
configMapGenerator:
  - name: hrl-orchestrator-config
    files:
      - orchestrator.toml
images:
  - name: hrl
    newTag: latest
