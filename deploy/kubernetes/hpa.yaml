# Scale the Deployment on CPU, measured against its request (2 CPUs a pod): the service is CPU-bound
# (the networks run at the core's peak), so CPU utilisation tracks load. 70 % leaves each pod room
# for a burst while a new one starts (ready 1-2 s after its container starts). Needs the metrics
# API (metrics-server).
#
# Scaling down closes the streams of the pods it removes (cleanly, on SIGTERM; their clients
# reconnect and warm up for 5 s), so it is slow: after 5 minutes of lower load, at most one pod
# every 2 minutes. Scaling up is immediate.
apiVersion: autoscaling/v2
kind: HorizontalPodAutoscaler
metadata:
  name: trajpred
  labels:
    app.kubernetes.io/name: trajpred
    app.kubernetes.io/component: server
spec:
  scaleTargetRef:
    apiVersion: apps/v1
    kind: Deployment
    name: trajpred
  minReplicas: 2
  maxReplicas: 10
  metrics:
    - type: Resource
      resource:
        name: cpu
        target:
          type: Utilization
          averageUtilization: 70
  behavior:
    scaleUp:
      stabilizationWindowSeconds: 0
      policies:
        - type: Percent
          value: 100
          periodSeconds: 15
        - type: Pods
          value: 4
          periodSeconds: 15
      selectPolicy: Max
    scaleDown:
      stabilizationWindowSeconds: 300
      policies:
        - type: Pods
          value: 1
          periodSeconds: 120
