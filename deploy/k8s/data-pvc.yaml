# The orchestrator's data_dir (/var/lib/hrl): orchestrator.sqlite and jobs/<job>/. Learner
# and evaluator pods mount it at the same path, so that checkpoints a learner writes are the
# paths an Evaluate or FineTune job names.
#
# ReadWriteOnce works while those pods run on the orchestrator's node (a one-node cluster,
# kind, minikube). On a multi-node cluster, patch accessModes to [ReadWriteMany] and pick a
# storage class that offers it (NFS, CephFS, a cloud file store).
apiVersion: v1
kind: PersistentVolumeClaim
metadata:
  name: hrl-data
spec:
  accessModes: [ReadWriteOnce]
  resources:
    requests:
      storage: 50Gi
