# A battery over a parameter grid as a Kubernetes Indexed Job: 8 pods, pod I runs slice I/8
# (deploy/run-shard.sh reads JOB_COMPLETION_INDEX, which the Job controller sets in every pod).
# The image holds the hitchbench binary on PATH and the project's bench-configs/ and deploy/
# under /opt/hitchbench; results go to a shared volume. When the Job is complete:
#   hitchbench merge /results/shard-*.json --out /results/merged.json
# (e.g. from a pod mounting the same claim). `kubectl apply -f battery-grid-job.yaml`.
apiVersion: batch/v1
kind: Job
metadata:
  name: hitchbench-battery-grid
spec:
  completionMode: Indexed
  completions: 8          # N: keep equal to SHARD_COUNT below
  parallelism: 8
  backoffLimit: 4         # a slice is deterministic: a retry recomputes the same results
  template:
    spec:
      restartPolicy: Never
      containers:
        - name: hitchbench
          image: registry.example.invalid/hitchbench:0.1.0
          workingDir: /opt/hitchbench
          command: ["/opt/hitchbench/deploy/run-shard.sh"]
          env:
            - name: SHARD_COUNT
              value: "8"
            - name: GRID
              value: "draft_gain_per_ref=0.1..1.5:8,slip_gain_per_slip=1..4:4"
            - name: RESULTS_DIR
              value: /results
          resources:
            requests:
              cpu: "2"        # a slice runs its jobs on the pod's cores
              memory: 1Gi
          volumeMounts:
            - name: results
              mountPath: /results
      volumes:
        - name: results
          persistentVolumeClaim:
            claimName: hitchbench-results
