# trajpred on Kubernetes: the serving image (top-level Dockerfile) as a Deployment.
#
#   kubectl apply -f deploy/kubernetes/        # this file, service.yaml, pdb.yaml, hpa.yaml
#
# The image is the one `docker build -t trajpred .` makes (docs/DEPLOY.md, "Container"); for a cluster, push it
# to a registry the nodes can pull from and set that name below (or `kubectl set image`).
#
# The service is stateless: every replica loads the same model from its image and answers any request.
# A WebSocket stream (/v1/stream) keeps its per-track windows in its own connection, so it needs no
# session stickiness beyond that connection, which the Service's load balancing never moves: a
# reconnecting client may land on any replica and warms its tracks up again (50 frames, 5 s at 10 Hz).
#
# scripts/kube_smoke.py runs this Deployment for real with `podman kube play` (docs/DEPLOY.md, "How it is
# tested, and what podman plays").
apiVersion: apps/v1
kind: Deployment
metadata:
  name: trajpred
  labels:
    app.kubernetes.io/name: trajpred
    app.kubernetes.io/component: server
spec:
  # No replicas: the HorizontalPodAutoscaler (hpa.yaml) owns the count, between its minReplicas and
  # maxReplicas; a replicas field here would reset it on every apply.
  revisionHistoryLimit: 5
  selector:
    matchLabels:
      app.kubernetes.io/name: trajpred
      app.kubernetes.io/component: server
  strategy:
    type: RollingUpdate
    rollingUpdate:
      # One new pod at a time and none taken away before its successor is ready: capacity never dips.
      maxSurge: 1
      maxUnavailable: 0
  template:
    metadata:
      labels:
        app.kubernetes.io/name: trajpred
        app.kubernetes.io/component: server
      annotations:
        # For a Prometheus that discovers pods by these conventional annotations.
        prometheus.io/scrape: "true"
        prometheus.io/port: "8000"
        prometheus.io/path: /metrics
    spec:
      # The service calls no Kubernetes API.
      automountServiceAccountToken: false
      # Without this, Kubernetes would put the Service's address into TRAJPRED_PORT
      # (tcp://10.x.y.z:8000, from the Service named trajpred), which is a setting of the service.
      enableServiceLinks: false
      # SIGTERM reaches PID 1 (the server, or with several processes their supervisor, which passes it
      # on): in-flight requests finish, streams close, exit 0 within about a second (in-flight requests
      # are allowed 10 s); plus the preStop pause.
      terminationGracePeriodSeconds: 30
      securityContext:
        # The image's user (Dockerfile: USER 10001:10001), numeric so that the kubelet can check it.
        runAsNonRoot: true
        runAsUser: 10001
        runAsGroup: 10001
        fsGroup: 10001
        seccompProfile:
          type: RuntimeDefault
      # Spread the replicas over nodes where possible, so that one node's drain or loss (and the
      # PodDisruptionBudget, pdb.yaml) leaves others serving.
      topologySpreadConstraints:
        - maxSkew: 1
          topologyKey: kubernetes.io/hostname
          whenUnsatisfiable: ScheduleAnyway
          labelSelector:
            matchLabels:
              app.kubernetes.io/name: trajpred
              app.kubernetes.io/component: server
      containers:
        - name: server
          image: trajpred:latest
          imagePullPolicy: IfNotPresent
          ports:
            - name: http
              containerPort: 8000
              protocol: TCP
          env:
            # Listen where the probes and the Service reach the pod.
            - name: TRAJPRED_HOST
              value: 0.0.0.0
            - name: TRAJPRED_PORT
              value: "8000"
            # One server process per CPU of the limit below (each with its own GIL, model sessions and
            # batcher, on one port). Set rather than left to its default, which counts the CPUs of the
            # container's cgroup quota: said here, it stays in step with the limit when one is edited.
            # Each process's inference threads are the image's (TRAJPRED_WORKERS and the ONNX Runtime
            # threads: docs/DEPLOY.md, "Container"): set them here too when the limit changes.
            - name: TRAJPRED_PROCESSES
              value: "2"
            # The processes' Prometheus files (multiprocess mode; /metrics sums them): in the
            # emptyDir below, in memory, as the root filesystem is read-only. The service makes a
            # fresh directory inside it at every start, so a restarted container never counts the
            # files of the one before. Only for several processes: with TRAJPRED_PROCESSES=1, drop it.
            - name: PROMETHEUS_MULTIPROC_DIR
              value: /run/trajpred/metrics
          resources:
            # Requests equal to limits: the Guaranteed QoS class, the last to be evicted, and whole
            # cores under the kubelet's static CPU manager. 2 CPUs are the machine the service and its
            # benchmarks are tuned on; the HorizontalPodAutoscaler measures utilisation against the
            # request. Memory: one server process peaked at 132 MB under benchmark load, and all of a
            # pod's processes are meant to stay under 250 MB; 512 MiB leaves room for bursts of large
            # requests (a limit crossed is an out-of-memory kill).
            requests:
              cpu: "2"
              memory: 512Mi
            limits:
              cpu: "2"
              memory: 512Mi
          # Allow up to 60 s to start (the model loads in 1-2 s on an idle node) before liveness counts.
          startupProbe:
            httpGet:
              path: /healthz
              port: http
            periodSeconds: 2
            timeoutSeconds: 2
            failureThreshold: 30
          # Alive: the event loop answers. Three misses 10 s apart restart the container.
          livenessProbe:
            httpGet:
              path: /healthz
              port: http
            periodSeconds: 10
            timeoutSeconds: 2
            failureThreshold: 3
          # Ready: both networks loaded and their manifest matches the code's contract (503 until then).
          # Unready pods get no traffic from the Service.
          readinessProbe:
            httpGet:
              path: /readyz
              port: http
            periodSeconds: 5
            timeoutSeconds: 2
            failureThreshold: 2
          lifecycle:
            # Keep serving for a few seconds after the pod is marked terminating, while the Service's
            # endpoints and the load balancers drop it, so that no new connection meets a closed port.
            preStop:
              exec:
                command: ["sleep", "5"]
          securityContext:
            allowPrivilegeEscalation: false
            privileged: false
            readOnlyRootFilesystem: true
            capabilities:
              drop: ["ALL"]
          volumeMounts:
            # The only writable places. The service writes no files itself; Python's tempfile and
            # multiprocessing use /tmp, and the server processes' metrics live in the second.
            - name: tmp
              mountPath: /tmp
            - name: metrics
              mountPath: /run/trajpred/metrics
      volumes:
        - name: tmp
          emptyDir:
            sizeLimit: 64Mi
        # Memory-backed (counted in the container's memory): a few MB of memory-mapped counters.
        - name: metrics
          emptyDir:
            medium: Memory
            sizeLimit: 32Mi
