# The CPU learner's cores. The limit equals the request on purpose: torch takes one thread per
# core it may use (the cgroup's CPU quota), so the learner computes with the same number of
# threads wherever the pod is scheduled, and a resumed run goes on as it began.
apiVersion: apps/v1
kind: StatefulSet
metadata:
  name: aerl-learner
spec:
  template:
    spec:
      containers:
        - name: learner
          resources:
            requests:
              cpu: "8"
            limits:
              cpu: "8"
