# The Deployment's pods behind one cluster address: REST (POST /v1/predict) and WebSocket streams
# (WS /v1/stream) on the same port, spread over the ready replicas only (readiness on /readyz).
#
# No session affinity: the service is stateless. A stream's per-track state lives in its own
# WebSocket connection, which stays on the pod it was opened to for its whole life (a TCP connection
# is never rebalanced), so it needs no session stickiness beyond that connection; every new request or
# connection may go to any replica. An ingress or load balancer in front must pass the WebSocket
# upgrade through and allow idle streams long enough timeouts, but needs no affinity either.
apiVersion: v1
kind: Service
metadata:
  name: trajpred
  labels:
    app.kubernetes.io/name: trajpred
    app.kubernetes.io/component: server
spec:
  type: ClusterIP
  sessionAffinity: None
  selector:
    app.kubernetes.io/name: trajpred
    app.kubernetes.io/component: server
  ports:
    - name: http
      port: 8000
      targetPort: http
      protocol: TCP
