# Phenotyping a field of rows in 4 shards: pod i runs `cutpose phenotype --rows /data/field
# --shard i/4` into /data/runs/phenotype-shard-i. The unit of a shard is a row (registration
# chains a row's stops), picked by the FNV-1a hash of the row's folder name, the rule
# `score --shard` applies to frames. A row's journals and outputs live on the shared volume:
# a retried index (backoffLimitPerIndex) skips its complete rows and resumes the others.
# Post-harvest rows, when recorded, sit in /data/field-post under the same names. When every
# index has completed, run phenotype-merge-job.yaml:
#   kubectl wait --for=condition=complete --timeout=24h job/cutpose-phenotype && kubectl apply -f phenotype-merge-job.yaml
# To use another N, change completions, parallelism and the /4 in CUTPOSE_SHARD (the merge
# Job's list of shards too). More shards than rows leaves some pods with nothing to do.
apiVersion: batch/v1
kind: Job
metadata:
  name: cutpose-phenotype
  labels: {app.kubernetes.io/name: cutpose, app.kubernetes.io/component: phenotype}
spec:
  completionMode: Indexed
  completions: 4
  parallelism: 4
  backoffLimitPerIndex: 3
  maxFailedIndexes: 0
  template:
    metadata:
      labels: {app.kubernetes.io/name: cutpose, app.kubernetes.io/component: phenotype}
    spec:
      restartPolicy: Never
      securityContext:
        runAsNonRoot: true
        runAsUser: 10001
        runAsGroup: 10001
        fsGroup: 10001
        seccompProfile: {type: RuntimeDefault}
      containers:
        - name: phenotype
          image: cutpose:0.1.0
          args:
            - phenotype
            - --rows
            - /data/field
            - --post=/data/field-post
            - --models=/models
            - --out=/data/runs/phenotype-shard-$(SHARD_INDEX)
          env:
            # The Job controller writes the index into this annotation (and JOB_COMPLETION_INDEX).
            - name: SHARD_INDEX
              valueFrom:
                fieldRef: {fieldPath: "metadata.annotations['batch.kubernetes.io/job-completion-index']"}
            - {name: CUTPOSE_SHARD, value: "$(SHARD_INDEX)/4"}
            - {name: CUTPOSE_LOG, value: warn}
          resources:
            requests: {cpu: "4", memory: 2Gi}
            limits: {memory: 4Gi}
          securityContext:
            allowPrivilegeEscalation: false
            capabilities: {drop: [ALL]}
          volumeMounts:
            - {name: models, mountPath: /models, readOnly: true}
            - {name: data, mountPath: /data}
      volumes:
        - name: models
          persistentVolumeClaim: {claimName: cutpose-models, readOnly: true}
        - name: data
          persistentVolumeClaim: {claimName: cutpose-data}
