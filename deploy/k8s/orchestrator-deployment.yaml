# One orchestrator: the SQLite store is the source of truth, so never more than one replica
# (Recreate: the old pod releases the store and the data volume before the new one starts).
apiVersion: apps/v1
kind: Deployment
metadata:
  name: hrl-orchestrator
  labels:
    app.kubernetes.io/name: hrl-orchestrator
spec:
  replicas: 1
  strategy:
    type: Recreate
  selector:
    matchLabels:
      app.kubernetes.io/name: hrl-orchestrator
  template:
    metadata:
      labels:
        app.kubernetes.io/name: hrl-orchestrator
    spec:
      # Least privilege: the image's non-root user (uid 10001; volumes become writable by
      # its group), the runtime's default seccomp profile.
      securityContext:
        runAsNonRoot: true
        runAsUser: 10001
        runAsGroup: 10001
        fsGroup: 10001
        seccompProfile:
          type: RuntimeDefault
      serviceAccountName: hrl-orchestrator
      # On SIGTERM it deletes the objects of the jobs it runs and marks them FAILED.
      terminationGracePeriodSeconds: 120
      containers:
        - name: orchestrator
          image: hrl
          imagePullPolicy: IfNotPresent
          # No privilege escalation, no capabilities, a read-only root file system (scratch
          # space is the /tmp emptyDir).
          securityContext:
            allowPrivilegeEscalation: false
            readOnlyRootFilesystem: true
            capabilities:
              drop: [ALL]
          command: [hrl-orchestrator, --config, /etc/hrl/orchestrator.toml, --log-format, json]
          env:
            - name: HRL_TOKEN
              valueFrom:
                secretKeyRef:
                  name: hrl-token
                  key: token
          ports:
            - name: grpc
              containerPort: 50070
          readinessProbe:
            tcpSocket:
              port: grpc
            periodSeconds: 5
          volumeMounts:
            - name: tmp
              mountPath: /tmp
            - name: config
              mountPath: /etc/hrl
              readOnly: true
            - name: data
              mountPath: /var/lib/hrl
      volumes:
        - name: config
          configMap:
            name: hrl-orchestrator-config
        - name: data
          persistentVolumeClaim:
            claimName: hrl-data
        - name: tmp
          emptyDir: {}
