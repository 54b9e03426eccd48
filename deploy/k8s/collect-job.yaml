# The paper's ball first pass (7,260 pre-grasps x 10 repeats) as a
# Kubernetes Indexed Job: each pod collects one shard into the shared
# volume; `handful collect` reads its shard from JOB_COMPLETION_INDEX
# (0 to completions - 1) and --shards (which must equal completions).
#
#   kubectl apply -f deploy/k8s/collect-job.yaml
#   kubectl wait --for=condition=complete job/handful-collect --timeout=4h
#   # then, from a pod or machine that mounts the volume:
#   handful collect --merge /data/ball-pass1
#
# A pod that fails is retried by the Job (backoffLimitPerIndex) and resumes
# from its complete files. The image is one you build with `handful` on
# its PATH; the claim is a ReadWriteMany volume every pod mounts.
apiVersion: batch/v1
kind: Job
metadata:
  name: handful-collect
spec:
  completionMode: Indexed
  completions: 16
  parallelism: 16
  backoffLimitPerIndex: 3
  template:
    spec:
      restartPolicy: Never
      containers:
        - name: collect
          image: registry.example.org/lab/handful:latest
          command:
            - handful
            - collect
            - --objects
            - ball
            - --seed
            - "7"
            - --shards
            - "16"
            - --jobs
            - "8"
            - --out
            - /data/ball-pass1
          resources:
            requests:
              cpu: "8"
              memory: 4Gi
          volumeMounts:
            - name: data
              mountPath: /data
      volumes:
        - name: data
          persistentVolumeClaim:
            claimName: handful-data
