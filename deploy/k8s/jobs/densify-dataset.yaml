# An Indexed Job: pod i of N densifies shard i/N of the frames
# (`wysiwyd densify-dataset --shard i/N`). N appears twice, in `completions`
# and in `--shard`; keep them equal (deploy/tests checks it). A pod that
# fails is retried for its own index only (backoffLimitPerIndex), and a
# rerun skips frames already written, so retries are cheap.
apiVersion: batch/v1
kind: Job
metadata:
  name: wysiwyd-densify-dataset
  labels:
    app.kubernetes.io/name: wysiwyd
    app.kubernetes.io/component: densify-dataset
spec:
  completionMode: Indexed
  completions: 4
  parallelism: 4
  backoffLimitPerIndex: 2
  ttlSecondsAfterFinished: 86400
  template:
    metadata:
      labels:
        app.kubernetes.io/name: wysiwyd
        app.kubernetes.io/component: densify-dataset
    spec:
      restartPolicy: Never
      automountServiceAccountToken: false
      securityContext:
        runAsNonRoot: true
        runAsUser: 10001
        runAsGroup: 10001
        # The volume's files become writable by the image's group.
        fsGroup: 10001
        seccompProfile:
          type: RuntimeDefault
      containers:
        - name: densify
          image: wysiwyd:latest
          imagePullPolicy: IfNotPresent
          args:
            - densify-dataset
            - --kitti
            - /data/in
            - --masks
            - /data/in/masks
            - --out
            - /data/out
            - --shard
            - $(JOB_COMPLETION_INDEX)/4
          env:
            # The Job controller sets this too; it is declared here so the
            # $(JOB_COMPLETION_INDEX) expansion in args does not depend on it.
            - name: JOB_COMPLETION_INDEX
              valueFrom:
                fieldRef:
                  fieldPath: metadata.annotations['batch.kubernetes.io/job-completion-index']
            - name: WYSIWYD_IFST_THREADS
              valueFrom:
                resourceFieldRef: {containerName: densify, resource: limits.cpu, divisor: "1"}
            - name: WYSIWYD_MDCNET_THREADS
              valueFrom:
                resourceFieldRef: {containerName: densify, resource: limits.cpu, divisor: "1"}
            - name: TOKIO_WORKER_THREADS
              valueFrom:
                resourceFieldRef: {containerName: densify, resource: limits.cpu, divisor: "1"}
          resources:
            requests: {cpu: "2", memory: 1Gi}
            limits: {cpu: "2", memory: 1Gi}
          securityContext:
            allowPrivilegeEscalation: false
            readOnlyRootFilesystem: true
            privileged: false
            capabilities:
              drop: [ALL]
          volumeMounts:
            - {name: dataset, mountPath: /data/in, subPath: in, readOnly: true}
            - {name: dataset, mountPath: /data/out, subPath: out}
            - {name: tmp, mountPath: /tmp}
      volumes:
        - name: dataset
          persistentVolumeClaim: {claimName: wysiwyd-dataset}
        - name: tmp
          emptyDir: {medium: Memory, sizeLimit: 64Mi}
