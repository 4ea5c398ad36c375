# Voluntary disruptions (node drains, cluster upgrades) evict at most one trajpred pod at a time,
# so the others keep serving while it is replaced. Streams on an evicted pod are closed cleanly on
# SIGTERM; their clients reconnect to another replica (through the Service) and warm up again.
# With the HorizontalPodAutoscaler's minimum of 2 replicas, one always stays.
apiVersion: policy/v1
kind: PodDisruptionBudget
metadata:
  name: trajpred
  labels:
    app.kubernetes.io/name: trajpred
    app.kubernetes.io/component: server
spec:
  maxUnavailable: 1
  selector:
    matchLabels:
      app.kubernetes.io/name: trajpred
      app.kubernetes.io/component: server
