# The artifact volume every acpstudy pod mounts at /artifacts: the study's expert, trial models
# and curves (Optuna artifacts). Pods on different nodes share it, so it must be ReadWriteMany:
# set storageClassName to an RWX class of your cluster (NFS, CephFS, Amazon EFS, Azure Files,
# Filestore, ...). Without one, use an S3-compatible store instead: `--artifacts s3://BUCKET`
# in the Jobs (an image built with --build-arg EXTRA_PACKAGES=boto3, AWS_* credentials in env)
# and drop this volume.
apiVersion: v1
kind: PersistentVolumeClaim
metadata:
  name: acpstudy-artifacts
  labels:
    app.kubernetes.io/part-of: acpstudy
spec:
  accessModes: ["ReadWriteMany"]
  # storageClassName: nfs-client
  resources:
    requests:
      storage: 20Gi
