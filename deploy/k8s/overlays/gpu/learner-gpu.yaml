# The GPU learner: one GPU (extended resources are requested through their limit), a few cores
# for everything torch does not put on the GPU, and a toleration for GPU nodes tainted
# nvidia.com/gpu (as many managed clusters do).
apiVersion: apps/v1
kind: StatefulSet
metadata:
  name: aerl-learner
spec:
  template:
    spec:
      tolerations:
        - key: nvidia.com/gpu
          operator: Exists
          effect: NoSchedule
      containers:
        - name: learner
          resources:
            requests:
              cpu: "4"
            limits:
              cpu: "4"
              nvidia.com/gpu: 1
