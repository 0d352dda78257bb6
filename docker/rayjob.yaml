# A KubeRay RayJob: a Ray cluster of the image built from docker/Dockerfile, the funnel run on it as a job
# (the same `curate run` command as the README's cluster section), the cluster deleted when the job ends.
#   kubectl apply -f docker/rayjob.yaml
#   kubectl logs -f job/ultrashape-curation        # the submitter's log: the job's output, the funnel table
# The job's driver joins the cluster through RAY_ADDRESS, which KubeRay sets. Every pod must reach the same input
# and output: here one ReadWriteMany volume (claim `curation-shared`) mounted at /shared on the head and every
# worker; or object storage: give --input/--output as s3:// (gs://, hf://) URLs and the storage credentials in a
# Secret `curation-storage` (AWS_ACCESS_KEY_ID, AWS_SECRET_ACCESS_KEY, AWS_REGION, AWS_ENDPOINT_URL, HF_TOKEN, ...),
# which every pod reads into its environment (`envFrom`, optional: absent, the pods start without it).
# tests/docker/test_cluster_files.py parses this file, its image and its entrypoint (with curate's parser).
apiVersion: ray.io/v1
kind: RayJob
metadata:
  name: ultrashape-curation
spec:
  entrypoint: curate run --input /shared/objaverse/hf-objaverse-v1 --output /shared/runs/objaverse --limit 10000
  shutdownAfterJobFinishes: true
  ttlSecondsAfterFinished: 3600
  backoffLimit: 2   # a rerun of the same command resumes from the ledger
  rayClusterSpec:
    rayVersion: "2.61.0"
    headGroupSpec:
      rayStartParams:
        num-cpus: "0"   # the head schedules and runs the driver; the funnel's actors go to the workers
        dashboard-host: "0.0.0.0"
      template:
        spec:
          containers:
            - name: ray-head
              image: ultrashape-curation:0.1.0
              envFrom:
                - secretRef: {name: curation-storage, optional: true}
              resources:
                requests: {cpu: "2", memory: 8Gi}
                limits: {cpu: "2", memory: 8Gi}
              ports:
                - {containerPort: 6379, name: gcs-server}
                - {containerPort: 8265, name: dashboard}
                - {containerPort: 10001, name: client}
              volumeMounts:
                - {name: shared, mountPath: /shared}
          volumes:
            - name: shared
              persistentVolumeClaim: {claimName: curation-shared}
    workerGroupSpecs:
      - groupName: cpu
        replicas: 4
        minReplicas: 4
        maxReplicas: 4
        rayStartParams: {}
        template:
          spec:
            containers:
              - name: ray-worker
                image: ultrashape-curation:0.1.0
                envFrom:
                  - secretRef: {name: curation-storage, optional: true}
                # The run starts (4 * 9 - 0.2) // engine.cpus_per_worker (0.9) = 39 funnel actors: 9 CPUs hold 10 of
                # them per pod, so all of them can be placed; memory for 10 objects at a typical few GiB each
                # (engine.object_memory_mb, 8 GiB by default, is each object's limit, not a reservation).
                resources:
                  requests: {cpu: "9", memory: 72Gi}
                  limits: {cpu: "9", memory: 72Gi}
                volumeMounts:
                  - {name: shared, mountPath: /shared}
            volumes:
              - name: shared
                persistentVolumeClaim: {claimName: curation-shared}
