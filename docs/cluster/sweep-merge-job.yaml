# The merge of docs/cluster/sweep-job.yaml's shards (apply it once that Job is complete).
apiVersion: batch/v1
kind: Job
metadata:
  name: cosim-sweep-merge
spec:
  backoffLimit: 1
  template:
    spec:
      restartPolicy: Never
      containers:
        - name: merge
          image: cosim:latest
          workingDir: /cosim
          command: ["/bin/sh", "-c"]
          args:
            - exec target/release/cosim sweep merge --out /out/current /out/current/shard-*-of-16
          volumeMounts:
            - { name: out, mountPath: /out }
      volumes:
        - name: out
          persistentVolumeClaim: { claimName: cosim-sweeps }
