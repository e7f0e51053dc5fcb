# The AERL learner: one pod that trains (SAC on torch, ES, the population) and is the Zenoh
# router the workers connect to, over mutual TLS with access control (zenoh/learner.json5).
#
# It runs `aerl grid`, which is idempotent: when the pod is rescheduled, the same command skips
# the finished cells and resumes the interrupted one from its newest checkpoint on the volume
# mounted at /runs. On SIGTERM the learner finishes its generation and writes a checkpoint, hence
# the long grace period. A StatefulSet of one replica never runs two learners on that volume at
# once. The overlays add resources (CPU, or GPU); change the grid with a patch (README.md).
apiVersion: v1
kind: Service
metadata:
  name: aerl-learner
  labels:
    app.kubernetes.io/name: aerl
    app.kubernetes.io/component: learner
spec:
  # Workers dial tls/aerl-learner:7447; the learner's certificate is made for this name.
  selector:
    app.kubernetes.io/name: aerl
    app.kubernetes.io/component: learner
  ports:
    - name: zenoh
      port: 7447
      targetPort: zenoh
      protocol: TCP
---
apiVersion: apps/v1
kind: StatefulSet
metadata:
  name: aerl-learner
  labels:
    app.kubernetes.io/name: aerl
    app.kubernetes.io/component: learner
spec:
  replicas: 1
  # The Service above (not headless: workers need its stable address, not per-pod DNS names).
  serviceName: aerl-learner
  selector:
    matchLabels:
      app.kubernetes.io/name: aerl
      app.kubernetes.io/component: learner
  # Deleting or scaling down the StatefulSet keeps the volume, and so every run directory.
  persistentVolumeClaimRetentionPolicy:
    whenDeleted: Retain
    whenScaled: Retain
  template:
    metadata:
      labels:
        app.kubernetes.io/name: aerl
        app.kubernetes.io/component: learner
      annotations:
        # `kubectl logs/exec aerl-learner-0` mean this container unless -c says otherwise.
        kubectl.kubernetes.io/default-container: learner
    spec:
      # Long enough for the generation in progress to end and its checkpoint to be written.
      terminationGracePeriodSeconds: 600
      # Never root: the images' user 10001; the volume and the Secret's files belong to its group.
      securityContext:
        runAsNonRoot: true
        runAsUser: 10001
        runAsGroup: 10001
        fsGroup: 10001
        seccompProfile:
          type: RuntimeDefault
      containers:
        - name: learner
          image: aerl-learner
          imagePullPolicy: IfNotPresent
          # The zenoh config names its certificates relative to the working directory
          # (certs/ca.pem, ...): the Secret is mounted at /work/certs.
          workingDir: /work
          # The image's ENTRYPOINT is `aerl`. Not `aerl train`, which refuses an existing run
          # directory: `aerl grid` starts, skips or resumes each cell as the volume says.
          args:
            - grid
            - /runs/grid
            - --presets
            - aesac
            - --envs
            - HalfCheetah-v5
            - --seeds
            - "0"
            - --local-workers
            - "0"
            - --zenoh-config
            - /etc/aerl/zenoh/learner.json5
          ports:
            - name: zenoh
              containerPort: 7447
              protocol: TCP
          resources:
            # The replay buffer (1M transitions) and torch; the overlays add CPU or a GPU.
            requests:
              memory: 8Gi
            limits:
              memory: 16Gi
          securityContext:
            allowPrivilegeEscalation: false
            readOnlyRootFilesystem: true
            capabilities:
              drop: ["ALL"]
          volumeMounts:
            - name: runs
              mountPath: /runs
            - name: tmp
              mountPath: /tmp
            - name: zenoh-config
              mountPath: /etc/aerl/zenoh
              readOnly: true
            - name: certs
              mountPath: /work/certs
              readOnly: true
        # Keeps the volume reachable for `kubectl cp` / `kubectl exec` (`aerl report` included)
        # after the grid is done (the learner container then exits and is restarted, finding
        # every cell finished). It only sleeps, and exits at once on SIGTERM.
        - name: runs
          image: aerl-learner
          imagePullPolicy: IfNotPresent
          workingDir: /runs
          command: ["/bin/sh", "-c", "trap 'exit 0' TERM INT; while :; do sleep 3600 & wait $!; done"]
          resources:
            requests:
              cpu: 10m
              memory: 16Mi
            limits:
              memory: 1Gi
          securityContext:
            allowPrivilegeEscalation: false
            readOnlyRootFilesystem: true
            capabilities:
              drop: ["ALL"]
          volumeMounts:
            - name: runs
              mountPath: /runs
      volumes:
        # The root filesystem is read-only; torch and the learner's scratch files go here.
        - name: tmp
          emptyDir: {}
        - name: zenoh-config
          configMap:
            name: aerl-zenoh
        - name: certs
          secret:
            secretName: aerl-learner-tls
            # Read by the pod's group (fsGroup) only.
            defaultMode: 0440
  volumeClaimTemplates:
    - metadata:
        name: runs
      spec:
        accessModes: ["ReadWriteOnce"]
        # The cluster's default StorageClass; set storageClassName for another. A checkpoint holds
        # the replay buffer (a few hundred MB) and each run keeps its newest two.
        resources:
          requests:
            storage: 100Gi
