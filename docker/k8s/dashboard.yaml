# optuna-dashboard over the study storage. It has no authentication and can write notes and
# attributes, so its Service is ClusterIP only (no Ingress, no LoadBalancer); reach it with
#
#   kubectl port-forward service/acpstudy-dashboard 8080:8080    # then http://127.0.0.1:8080
#
# The arguments are those of the `dashboard` service of docker/compose.yaml.
apiVersion: v1
kind: Service
metadata:
  name: acpstudy-dashboard
  labels:
    app.kubernetes.io/name: acpstudy-dashboard
    app.kubernetes.io/part-of: acpstudy
spec:
  type: ClusterIP
  selector:
    app.kubernetes.io/name: acpstudy-dashboard
  ports:
    - name: http
      port: 8080
      targetPort: 8080
---
apiVersion: apps/v1
kind: Deployment
metadata:
  name: acpstudy-dashboard
  labels:
    app.kubernetes.io/name: acpstudy-dashboard
    app.kubernetes.io/part-of: acpstudy
spec:
  replicas: 1
  selector:
    matchLabels:
      app.kubernetes.io/name: acpstudy-dashboard
  template:
    metadata:
      labels:
        app.kubernetes.io/name: acpstudy-dashboard
        app.kubernetes.io/part-of: acpstudy
    spec:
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
        - name: dashboard
          image: acpstudy:latest
          imagePullPolicy: IfNotPresent
          args:
            - dashboard
            - --storage
            - postgresql://$(POSTGRES_USER):$(POSTGRES_PASSWORD)@postgres:5432/$(POSTGRES_DB)
            - --host
            - 0.0.0.0
            - --port
            - "8080"
            - --artifacts
            - /artifacts
          envFrom:
            - secretRef:
                name: acpstudy-postgres
          ports:
            - name: http
              containerPort: 8080
          readinessProbe:
            httpGet:
              path: /api/studies
              port: http
            periodSeconds: 10
          resources:
            requests:
              cpu: 100m
              memory: 512Mi
          volumeMounts:
            - name: artifacts
              mountPath: /artifacts
      volumes:
        - name: artifacts
          persistentVolumeClaim:
            claimName: acpstudy-artifacts
