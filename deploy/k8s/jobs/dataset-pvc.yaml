# The dataset: /in (KITTI layout: velodyne/, calib/, label_2/, masks/) and
# /out (the densified velodyne/). ReadWriteMany because the shards' pods run
# on several nodes at once.
apiVersion: v1
kind: PersistentVolumeClaim
metadata:
  name: wysiwyd-dataset
  labels:
    app.kubernetes.io/name: wysiwyd
    app.kubernetes.io/component: densify-dataset
spec:
  accessModes: [ReadWriteMany]
  resources:
    requests: {storage: 100Gi}
