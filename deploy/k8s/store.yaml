# The study store shared by every replica: one directory per study, derived files. It must
# be ReadWriteMany; pick the storage class of a shared file system in the cluster.
apiVersion: v1
kind: PersistentVolumeClaim
metadata:
  name: voxcast-store
  namespace: voxcast
spec:
  accessModes: [ReadWriteMany]
  storageClassName: shared-fs
  resources:
    requests:
      storage: 2Ti
