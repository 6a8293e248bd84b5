# The service pods. Pod Security "restricted": non-root (the image's numeric
# user), read-only root filesystem, no privilege escalation, no capabilities,
# the runtime's seccomp profile.
apiVersion: apps/v1
kind: Deployment
metadata:
  name: wysiwyd
  labels:
    app.kubernetes.io/name: wysiwyd
    app.kubernetes.io/component: server
spec:
  # No `replicas`: the HorizontalPodAutoscaler owns it (hpa.yaml), and a
  # re-apply would otherwise reset the count it chose.
  revisionHistoryLimit: 5
  selector:
    matchLabels:
      app.kubernetes.io/name: wysiwyd
      app.kubernetes.io/component: server
  strategy:
    type: RollingUpdate
    rollingUpdate:
      # Start the new pod (model load and warm-up) before an old one stops.
      maxSurge: 1
      maxUnavailable: 0
  template:
    metadata:
      labels:
        app.kubernetes.io/name: wysiwyd
        app.kubernetes.io/component: server
    spec:
      automountServiceAccountToken: false
      # preStop sleep (5 s) + drain (WYSIWYD_DRAIN_TIMEOUT_S, 20 s) + 10 s of
      # margin; past this the kubelet sends SIGKILL.
      terminationGracePeriodSeconds: 35
      securityContext:
        runAsNonRoot: true
        runAsUser: 10001
        runAsGroup: 10001
        seccompProfile:
          type: RuntimeDefault
      topologySpreadConstraints:
        # Spread over zones and nodes, but schedule anyway when it cannot
        # (a small cluster should still scale up). pod-template-hash spreads
        # each rollout's pods on their own.
        - maxSkew: 1
          topologyKey: topology.kubernetes.io/zone
          whenUnsatisfiable: ScheduleAnyway
          labelSelector:
            matchLabels:
              app.kubernetes.io/name: wysiwyd
              app.kubernetes.io/component: server
          matchLabelKeys: [pod-template-hash]
        - maxSkew: 1
          topologyKey: kubernetes.io/hostname
          whenUnsatisfiable: ScheduleAnyway
          labelSelector:
            matchLabels:
              app.kubernetes.io/name: wysiwyd
              app.kubernetes.io/component: server
          matchLabelKeys: [pod-template-hash]
      containers:
        - name: wysiwyd
          image: wysiwyd:latest
          imagePullPolicy: IfNotPresent
          args: [serve]
          ports:
            - {name: grpc, containerPort: 50051, protocol: TCP}
            - {name: http, containerPort: 8080, protocol: TCP}
          env:
            - {name: WYSIWYD_GRPC_ADDR, value: "0.0.0.0:50051"}
            - {name: WYSIWYD_HTTP_ADDR, value: "0.0.0.0:8080"}
            - {name: WYSIWYD_DRAIN_TIMEOUT_S, value: "20"}
            # Connections older than 5 minutes get a graceful GOAWAY (calls in
            # progress finish), so clients of the ClusterIP Service reconnect
            # and spread over new pods after a scale-up.
            - {name: WYSIWYD_MAX_CONNECTION_AGE_S, value: "300"}
            - {name: RUST_LOG, value: info}
            # Thread counts follow the CPU limit (rounded up to whole cores):
            # tokio's worker threads and each model's session workers, each
            # with one ONNX Runtime intra-op thread (the measured default:
            # two 1-thread sessions beat one 2-thread session on 2 cores).
            - name: TOKIO_WORKER_THREADS
              valueFrom:
                resourceFieldRef: {containerName: wysiwyd, resource: limits.cpu, divisor: "1"}
            - name: WYSIWYD_IFST_WORKERS
              valueFrom:
                resourceFieldRef: {containerName: wysiwyd, resource: limits.cpu, divisor: "1"}
            - name: WYSIWYD_MDCNET_WORKERS
              valueFrom:
                resourceFieldRef: {containerName: wysiwyd, resource: limits.cpu, divisor: "1"}
            - {name: WYSIWYD_IFST_THREADS, value: "1"}
            - {name: WYSIWYD_MDCNET_THREADS, value: "1"}
            # TLS and bearer tokens (README "TLS and authentication"), from a
            # Secret mounted at /etc/wysiwyd/tls (see volumes below):
            # - {name: WYSIWYD_TLS_CERT, value: /etc/wysiwyd/tls/tls.crt}
            # - {name: WYSIWYD_TLS_KEY, value: /etc/wysiwyd/tls/tls.key}
            # - {name: WYSIWYD_TLS_CLIENT_CA, value: /etc/wysiwyd/tls/ca.crt}   # mTLS
            # - {name: WYSIWYD_AUTH_TOKEN_FILE, value: /etc/wysiwyd/tls/tokens}
            # - {name: WYSIWYD_AUTH_EXEMPT_HEALTH, value: "true"}
            # kubelet's gRPC probes speak plaintext only: with TLS switch the
            # probes below to httpGet {scheme: HTTPS, path: /health/ready}
            # (kubelet does not verify the certificate; exempt health, or
            # give the probe an authorization header).
          resources:
            # requests == limits: Guaranteed QoS, so the pod keeps whole
            # cores and the latency figures hold.
            requests: {cpu: "2", memory: 1Gi}
            limits: {cpu: "2", memory: 1Gi}
          startupProbe:
            # Model load and warm-up at every bucket shape: up to 2 minutes.
            grpc: {port: 50051}
            periodSeconds: 2
            timeoutSeconds: 3
            failureThreshold: 60
          readinessProbe:
            # grpc.health.v1: SERVING once the models are warm, NOT_SERVING
            # while draining. A saturated pod answers late, not never: 3 s
            # timeouts, 3 misses before it leaves the endpoints.
            grpc: {port: 50051}
            periodSeconds: 5
            timeoutSeconds: 3
            failureThreshold: 3
            successThreshold: 1
          livenessProbe:
            # The process answers; a full queue is not a reason to restart it.
            httpGet: {path: /health/live, port: http}
            periodSeconds: 10
            timeoutSeconds: 5
            failureThreshold: 6
          lifecycle:
            preStop:
              # Keeps serving while the endpoint removal reaches every
              # kube-proxy and client resolver; SIGTERM (the drain) follows.
              # The `sleep` action (Kubernetes >= 1.30) because the image
              # has no shell and no sleep binary to exec.
              sleep: {seconds: 5}
          securityContext:
            allowPrivilegeEscalation: false
            readOnlyRootFilesystem: true
            privileged: false
            capabilities:
              drop: [ALL]
          volumeMounts:
            - {name: tmp, mountPath: /tmp}
            # - {name: tls, mountPath: /etc/wysiwyd/tls, readOnly: true}
      volumes:
        # - name: tls
        #   secret: {secretName: wysiwyd-tls}   # keys tls.crt, tls.key, ca.crt, tokens
        # The root filesystem is read-only; anything that wants a scratch
        # file (ONNX Runtime, a profiler) gets a small tmpfs.
        - name: tmp
          emptyDir: {medium: Memory, sizeLimit: 64Mi}
