#!/usr/bin/env bash
# Makes the certificates of an AERL cluster under mutual TLS:
#   DIR/ca.pem, DIR/ca.key          the cluster's own certificate authority
#   DIR/learner.pem, learner.key    CN=aerl-learner, valid for the given host names/addresses
#   DIR/worker.pem, worker.key      CN=aerl-worker (every worker may share it)
# The access-control rules in zenoh/learner.json5 tell learner from workers by these CNs.
#
# Usage: deploy/make-certs.sh DIR [LEARNER_HOST ...]   (default host: localhost and 127.0.0.1)
set -euo pipefail
dir=${1:?usage: make-certs.sh DIR [LEARNER_HOST ...]}
shift
hosts=("$@")
[ ${#hosts[@]} -gt 0 ] || hosts=(localhost 127.0.0.1)
command -v openssl >/dev/null || { echo "make-certs.sh: needs openssl (apt-get install openssl)" >&2; exit 1; }
mkdir -p "$dir"
cd "$dir"
days=825
openssl req -x509 -newkey ec -pkeyopt ec_paramgen_curve:P-256 -nodes -days "$days" \
    -subj "/CN=aerl-cluster-ca" -keyout ca.key -out ca.pem 2>/dev/null
san=""
for h in "${hosts[@]}"; do
    if [[ $h =~ ^[0-9.]+$ || $h == *:* ]]; then san+="IP:$h,"; else san+="DNS:$h,"; fi
done
issue() { # name CN [SAN]
    openssl req -newkey ec -pkeyopt ec_paramgen_curve:P-256 -nodes -subj "/CN=$2" \
        -keyout "$1.key" -out "$1.csr" 2>/dev/null
    local ext="$1.ext"
    printf 'basicConstraints=CA:FALSE\nkeyUsage=digitalSignature\nextendedKeyUsage=serverAuth,clientAuth\n' > "$ext"
    [ -z "${3:-}" ] || printf 'subjectAltName=%s\n' "$3" >> "$ext"
    openssl x509 -req -in "$1.csr" -CA ca.pem -CAkey ca.key -CAcreateserial -days "$days" \
        -extfile "$ext" -out "$1.pem" 2>/dev/null
    rm -f "$1.csr" "$ext"
}
issue learner aerl-learner "${san%,}"
issue worker aerl-worker "DNS:aerl-worker"
chmod 600 ./*.key
echo "make-certs.sh: CA, learner (${hosts[*]}) and worker certificates in $dir"
