# A sweep on Kubernetes: an Indexed Job with one pod per shard, then a merge Job.
#
#   kubectl apply -f docs/cluster/sweep-job.yaml        # the shards
#   kubectl wait --for=condition=complete job/cosim-sweep --timeout=1h
#   kubectl apply -f docs/cluster/sweep-merge-job.yaml  # the merge
#
# Each pod runs exactly `cosim sweep FILE --shard I/N` with I = JOB_COMPLETION_INDEX + 1
# (the index counts from 0, shards from 1) and N = the Job's completions. The shards write to
# one shared volume (a ReadWriteMany claim named cosim-sweeps); a failed pod is retried alone
# (backoffLimitPerIndex) and the merge equals a single-machine run byte for byte.
# The image holds the repository with `cosim` built (e.g. a Dockerfile with
# `cargo build --release -p cosim` over this repository); set it below.
apiVersion: batch/v1
kind: Job
metadata:
  name: cosim-sweep
spec:
  completionMode: Indexed
  completions: 16
  parallelism: 16
  backoffLimitPerIndex: 2
  template:
    spec:
      restartPolicy: Never
      containers:
        - name: shard
          image: cosim:latest
          workingDir: /cosim
          env:
            - name: SWEEP
              value: sweeps/current.toml
            - name: SHARDS
              value: "16"
          command: ["/bin/sh", "-c"]
          args:
            - >-
              exec target/release/cosim sweep "$SWEEP" --quiet
              --shard "$((JOB_COMPLETION_INDEX + 1))/$SHARDS" --threads 2
              --out "/out/$(basename "$SWEEP" .toml)/shard-$((JOB_COMPLETION_INDEX + 1))-of-$SHARDS"
          resources:
            requests: { cpu: "2", memory: 512Mi }
          volumeMounts:
            - { name: out, mountPath: /out }
      volumes:
        - name: out
          persistentVolumeClaim: { claimName: cosim-sweeps }
