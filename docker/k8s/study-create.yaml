# Creates the study once (or resumes it: same name, task and method), builds or loads its expert
# and stores the expert in the artifact volume, then exits. Run it before the workers:
#
#   kubectl create configmap acpstudy-study --from-file=study.yaml=docker/study.yaml
#   kubectl apply -f docker/k8s/study-create.yaml
#   kubectl wait --for=condition=complete job/acpstudy-study-create --timeout=60m
#
# Its arguments are those of the `init` service of docker/compose.yaml. The storage URL is built
# from the Secret acpstudy-postgres (see postgres.yaml) by Kubernetes' $(VAR) expansion.
apiVersion: batch/v1
kind: Job
metadata:
  name: acpstudy-study-create
  labels:
    app.kubernetes.io/name: acpstudy-study-create
    app.kubernetes.io/part-of: acpstudy
spec:
  backoffLimit: 3
  template:
    metadata:
      labels:
        app.kubernetes.io/name: acpstudy-study-create
        app.kubernetes.io/part-of: acpstudy
    spec:
      restartPolicy: OnFailure
      securityContext:
        runAsNonRoot: true
        runAsUser: 1000
        runAsGroup: 1000
        fsGroup: 1000  # makes the volumes writable by the image's acpstudy user
      initContainers:
        - name: wait-for-postgres
          image: postgres:16
          command: ["sh", "-c", "until pg_isready -h postgres -p 5432; do echo waiting for postgres; sleep 2; done"]
      containers:
        - name: study-create
          # build with docker/Dockerfile and push to a registry the cluster pulls from; replace
          # the name (kind/minikube: `kind load docker-image acpstudy:latest` works as it is)
          image: acpstudy:latest
          imagePullPolicy: IfNotPresent
          # the image's entry point is `acpstudy`
          args:
            - study
            - create
            - --study
            - acpstudy
            - --config
            - /config/study.yaml
            - --storage
            - postgresql://$(POSTGRES_USER):$(POSTGRES_PASSWORD)@postgres:5432/$(POSTGRES_DB)
            - --artifacts
            - /artifacts
          envFrom:
            - secretRef:
                name: acpstudy-postgres
          resources:
            requests:
              cpu: "1"
              memory: 2Gi
          volumeMounts:
            - name: artifacts
              mountPath: /artifacts
            - name: cache
              mountPath: /cache
            - name: config
              mountPath: /config
              readOnly: true
      volumes:
        - name: artifacts
          persistentVolumeClaim:
            claimName: acpstudy-artifacts
        - name: cache
          emptyDir: {}
        - name: config
          configMap:
            name: acpstudy-study
