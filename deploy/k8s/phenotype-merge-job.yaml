# After cutpose-phenotype has completed: the four shards' row folders gathered under
# /data/runs/phenotype (hard links on the same volume) and the summary over every row
# (rows.csv, plots.csv, field.json) written as one unsharded run would. merge refuses an
# incomplete or missing shard, so running it early fails instead of writing a partial result.
apiVersion: batch/v1
kind: Job
metadata:
  name: cutpose-phenotype-merge
  labels: {app.kubernetes.io/name: cutpose, app.kubernetes.io/component: phenotype-merge}
spec:
  backoffLimit: 2
  template:
    metadata:
      labels: {app.kubernetes.io/name: cutpose, app.kubernetes.io/component: phenotype-merge}
    spec:
      restartPolicy: Never
      securityContext:
        runAsNonRoot: true
        runAsUser: 10001
        runAsGroup: 10001
        fsGroup: 10001
        seccompProfile: {type: RuntimeDefault}
      containers:
        - name: merge
          image: cutpose:0.1.0
          args:
            - phenotype
            - merge
            - /data/runs/phenotype-shard-0
            - /data/runs/phenotype-shard-1
            - /data/runs/phenotype-shard-2
            - /data/runs/phenotype-shard-3
            - --out=/data/runs/phenotype
          resources:
            requests: {cpu: 500m, memory: 256Mi}
            limits: {memory: 1Gi}
          securityContext:
            allowPrivilegeEscalation: false
            capabilities: {drop: [ALL]}
          volumeMounts:
            - {name: data, mountPath: /data}
      volumes:
        - name: data
          persistentVolumeClaim: {claimName: cutpose-data}
