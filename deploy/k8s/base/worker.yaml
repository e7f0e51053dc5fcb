# AERL rollout workers: stateless Zenoh clients of the learner's router (Service aerl-learner)
# over mutual TLS, each running --slots episodes at once, one core each. Scale the count with
# `kubectl scale deployment aerl-worker --replicas=N`: the learner uses whoever is connected,
# and re-issues the task of a worker that goes away, so workers may come and go at any time.
#
# Slots follow the CPU request: --slots is $(AERL_SLOTS), which Kubernetes fills with
# resources.requests.cpu in whole cores. To change the slots per pod, change requests.cpu and
# limits.cpu together (whole cores, equal); nothing else (README.md).
apiVersion: apps/v1
kind: Deployment
metadata:
  name: aerl-worker
  labels:
    app.kubernetes.io/name: aerl
    app.kubernetes.io/component: worker
spec:
  replicas: 4
  selector:
    matchLabels:
      app.kubernetes.io/name: aerl
      app.kubernetes.io/component: worker
  template:
    metadata:
      labels:
        app.kubernetes.io/name: aerl
        app.kubernetes.io/component: worker
    spec:
      # SIGTERM: a worker finishes its episode; anything unfinished is re-issued elsewhere.
      terminationGracePeriodSeconds: 30
      # Never root: the image's user 10001; the Secret's files belong to its group.
      securityContext:
        runAsNonRoot: true
        runAsUser: 10001
        runAsGroup: 10001
        fsGroup: 10001
        seccompProfile:
          type: RuntimeDefault
      containers:
        - name: worker
          image: aerl-worker
          imagePullPolicy: IfNotPresent
          # The zenoh config names its certificates relative to the working directory
          # (certs/ca.pem, ...): the Secret is mounted at /work/certs.
          workingDir: /work
          # The image's ENTRYPOINT is `aerl-worker`. --connect replaces the config's endpoint.
          args:
            - --zenoh-config
            - /etc/aerl/zenoh/worker.json5
            - --connect
            - tls/aerl-learner:7447
            - --slots
            - $(AERL_SLOTS)
          env:
            - name: AERL_SLOTS
              valueFrom:
                resourceFieldRef:
                  containerName: worker
                  resource: requests.cpu
                  divisor: "1"
          resources:
            requests:
              cpu: "2"
              memory: 512Mi
            limits:
              cpu: "2"
              memory: 1Gi
          securityContext:
            allowPrivilegeEscalation: false
            readOnlyRootFilesystem: true
            capabilities:
              drop: ["ALL"]
          volumeMounts:
            - name: tmp
              mountPath: /tmp
            - name: zenoh-config
              mountPath: /etc/aerl/zenoh
              readOnly: true
            - name: certs
              mountPath: /work/certs
              readOnly: true
      volumes:
        - name: tmp
          emptyDir: {}
        - name: zenoh-config
          configMap:
            name: aerl-zenoh
        - name: certs
          secret:
            secretName: aerl-worker-tls
            # Read by the pod's group (fsGroup) only.
            defaultMode: 0440
