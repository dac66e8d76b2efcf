# N acpstudy workers as one Job, after Optuna's Kubernetes example (optuna-examples/kubernetes):
# `parallelism` pods run at once, each pulls trials from the PostgreSQL storage until the study
# holds --n-trials finished trials, then exits 0. `completions` equals `parallelism`, so the Job
# is complete when every worker has seen the study finished. Start it once study-create is done:
#
#   kubectl apply -f docker/k8s/workers.yaml
#   kubectl logs -f job/acpstudy-worker          # one pod's log; `-l app.kubernetes.io/name=acpstudy-worker` for all
#
# More workers: edit parallelism and completions (a running Job's parallelism can be changed with
# `kubectl patch job acpstudy-worker -p '{"spec":{"parallelism":8}}'`).
# A failed or evicted pod is replaced (backoffLimit counts these); its trial was marked FAIL and
# re-enqueued (SIGTERM) or is failed by the heartbeat check, and another worker retries it.
# The arguments are those of the `worker` service of docker/compose.yaml.
apiVersion: batch/v1
kind: Job
metadata:
  name: acpstudy-worker
  labels:
    app.kubernetes.io/name: acpstudy-worker
    app.kubernetes.io/part-of: acpstudy
spec:
  parallelism: 4
  completions: 4
  backoffLimit: 8
  template:
    metadata:
      labels:
        app.kubernetes.io/name: acpstudy-worker
        app.kubernetes.io/part-of: acpstudy
    spec:
      restartPolicy: OnFailure
      # the worker marks its running trial FAIL and re-enqueues it on SIGTERM
      terminationGracePeriodSeconds: 30
      securityContext:
        runAsNonRoot: true
        runAsUser: 1000
        runAsGroup: 1000
        fsGroup: 1000
      initContainers:
        - name: wait-for-postgres
          image: postgres:16
          command: ["sh", "-c", "until pg_isready -h postgres -p 5432; do echo waiting for postgres; sleep 2; done"]
      containers:
        - name: worker
          image: acpstudy:latest
          imagePullPolicy: IfNotPresent
          args:
            - worker
            - --study
            - acpstudy
            - --storage
            - postgresql://$(POSTGRES_USER):$(POSTGRES_PASSWORD)@postgres:5432/$(POSTGRES_DB)
            - --n-trials
            - "100"
            - --artifacts
            - /artifacts
          envFrom:
            - secretRef:
                name: acpstudy-postgres
          resources:
            # one torch thread per worker (ACPSTUDY_TORCH_THREADS=1 in the image): one core each
            requests:
              cpu: "1"
              memory: 2Gi
            limits:
              memory: 4Gi
          volumeMounts:
            - name: artifacts
              mountPath: /artifacts
            - name: cache
              mountPath: /cache
      volumes:
        - name: artifacts
          persistentVolumeClaim:
            claimName: acpstudy-artifacts
        - name: cache
          emptyDir: {}  # the expert is downloaded from the artifact store into it
