#!/usr/bin/env bash
# Make the certificates and credentials of a secured evcatcher deployment (docs/security.md).
#
#   deploy/certs/make-certs.sh OUT_DIR HOST=ADDRESS[,ADDRESS...] [HOST=ADDRESS...]
#   e.g. deploy/certs/make-certs.sh /etc/evcatcher/pki jetson=192.168.50.2 laptop=127.0.0.1
#
# Writes into OUT_DIR (created, mode 700; an existing CA is reused, existing files are kept):
#   ca.pem, ca.key                 the deployment's certificate authority (keep ca.key offline)
#   router-HOST.pem / .key         one per host: its router's certificate, the host's addresses
#                                  and localhost as subject alternative names, CN router-HOST
#   SERVICE.pem / .key             one per service, CN = the service name: the identity the
#                                  routers' access control matches (sensor, infer, estimate,
#                                  actuate, viz, operator for e-stop tools)
#   credentials.txt                zenoh's user:password dictionary with a random password per
#                                  service and per router (mode 600)
# Keys never belong in the repository: deploy/certs/.gitignore refuses them.
set -euo pipefail

if [[ $# -lt 2 ]]; then
    sed -n '2,16p' "$0" | sed 's/^# \{0,1\}//'
    exit 2
fi
out=$1
shift
days=${EVCATCHER_CERT_DAYS:-825}
services=(sensor infer estimate actuate viz operator)
for spec in "$@"; do
    host=${spec%%=*}
    if [[ $spec != *=?* || ! $host =~ ^[A-Za-z0-9_-]+$ ]]; then
        echo "make-certs.sh: '$spec' is not HOST=ADDRESS[,ADDRESS...]" >&2
        exit 2
    fi
done

# quietly COMMAND...: run it, showing its output only when it fails.
quietly() {
    local log
    log=$(mktemp)
    if ! "$@" >"$log" 2>&1; then
        cat "$log" >&2
        rm -f "$log"
        echo "make-certs.sh: failed: $*" >&2
        exit 1
    fi
    rm -f "$log"
}

umask 077
mkdir -p "$out"
cd "$out"

if [[ ! -f ca.key ]]; then
    quietly openssl req -x509 -newkey ec -pkeyopt ec_paramgen_curve:prime256v1 -nodes \
        -keyout ca.key -out ca.pem -days "$days" -subj "/CN=evcatcher-ca" \
        -addext "basicConstraints=critical,CA:TRUE" \
        -addext "keyUsage=critical,keyCertSign,cRLSign"
fi

# issue NAME SAN EXTENDED_USAGE: a P-256 key and a CA-signed certificate with CN NAME.
issue() {
    local name=$1 san=$2 usage=$3
    [[ -f "$name.pem" && -f "$name.key" ]] && return 0
    quietly openssl req -newkey ec -pkeyopt ec_paramgen_curve:prime256v1 -nodes \
        -keyout "$name.key" -out "$name.csr" -subj "/CN=$name"
    printf 'basicConstraints=CA:FALSE\nkeyUsage=critical,digitalSignature\nextendedKeyUsage=%s\nsubjectAltName=%s\n' \
        "$usage" "$san" >"$name.ext"
    quietly openssl x509 -req -in "$name.csr" -CA ca.pem -CAkey ca.key -CAcreateserial \
        -out "$name.pem" -days "$days" -extfile "$name.ext"
    rm -f "$name.csr" "$name.ext"
}

password() { openssl rand -hex 24; }

touch credentials.txt
add_user() {
    grep -q "^$1:" credentials.txt || printf '%s:%s\n' "$1" "$(password)" >>credentials.txt
}

for spec in "$@"; do
    host=${spec%%=*}
    addresses=${spec#*=}
    san="DNS:localhost,IP:127.0.0.1"
    IFS=, read -ra list <<<"$addresses"
    for address in "${list[@]}"; do
        if [[ $address =~ ^[0-9.]+$ || $address == *:* ]]; then
            san+=",IP:$address"
        else
            san+=",DNS:$address"
        fi
    done
    # A router both accepts (server) and opens (client) links to other hosts' routers.
    issue "router-$host" "$san" "serverAuth,clientAuth"
    add_user "router-$host"
done
for service in "${services[@]}"; do
    issue "$service" "DNS:$service" "clientAuth"
    add_user "$service"
done
chmod 600 ./*.key credentials.txt
echo "wrote $(ls | wc -l) files to $out (CA: $out/ca.pem)"
