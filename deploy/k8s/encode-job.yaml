# One encode as a Kubernetes Job: submits the encode of STUDY to the service and follows it
# (WatchJob) until it ends; the Job succeeds when the encode does. Set STUDY and the codec
# flags, then: kubectl apply -f encode-job.yaml
apiVersion: batch/v1
kind: Job
metadata:
  generateName: voxcast-encode-
  namespace: voxcast
spec:
  backoffLimit: 2
  ttlSecondsAfterFinished: 86400
  template:
    spec:
      restartPolicy: Never
      containers:
        - name: encode
          image: voxcast:latest
          command: [sh, -c]
          args:
            - >-
              VOXCAST_TOKEN=$(cat /etc/voxcast/admin-token)
              voxcast --server dns:///voxcast.voxcast.svc.cluster.local:50051 --tls-ca /etc/voxcast/tls.crt
              encode "$STUDY" --codec esw --quiet
          env:
            - {name: STUDY, value: "replace-with-a-study-id"}
          volumeMounts:
            - {name: secret, mountPath: /etc/voxcast, readOnly: true}
      volumes:
        - name: secret
          secret:
            secretName: voxcast
            defaultMode: 0400
            items:
              - {key: tls.crt, path: tls.crt}
              - {key: admin-token, path: admin-token}
