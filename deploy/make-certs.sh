#!/usr/bin/env bash
# Make the certificates of a vtrack fleet for zenoh's mutual TLS (docs/security.md).
#
#   deploy/make-certs.sh [-d DAYS] [-H HOST]... OUT_DIR VEHICLE_ID...
#
# Writes, with openssl only:
#   OUT_DIR/ca.pem, OUT_DIR/ca-key.pem          the fleet's certificate authority (keep ca-key.pem offline)
#   OUT_DIR/router/{cert,key}.pem               the ground station's zenoh router (`vtrack router`),
#                                               CN vtrack-router, subjectAltName localhost, 127.0.0.1, ::1
#                                               and every -H HOST (a DNS name or an IP address)
#   OUT_DIR/ground-station/{cert,key}.pem       the ground station's operator identity (the `vtrack` CLI),
#                                               CN ground-station: the only one allowed to send a vehicle
#                                               a trajectory or a command (deploy/zenoh-router.json5)
#   OUT_DIR/<VEHICLE_ID>/{cert,key}.pem         one per vehicle, CN = its vehicle id (crawler1, ...)
# Keys are ECDSA P-256 (PKCS#8, mode 600); certificates are valid DAYS days (default 825).
# Re-running with the same OUT_DIR keeps the CA and re-issues the other certificates.
set -euo pipefail

usage() {
    echo "usage: $0 [-d DAYS] [-H HOST]... OUT_DIR VEHICLE_ID..." >&2
    exit 2
}

days=825
hosts=()
while getopts "d:H:h" opt; do
    case "$opt" in
        d) days="$OPTARG" ;;
        H) hosts+=("$OPTARG") ;;
        *) usage ;;
    esac
done
shift $((OPTIND - 1))
[ "$#" -ge 2 ] || usage
out="$1"
shift

for id in "$@"; do
    # A vehicle id is one zenoh key chunk (vtrack/<id>/...) and a certificate common name.
    [[ "$id" =~ ^[A-Za-z0-9_-]+$ ]] || { echo "$0: bad vehicle id '$id' (letters, digits, _ and - only)" >&2; exit 2; }
    case "$id" in router | ground-station) echo "$0: '$id' is reserved" >&2; exit 2 ;; esac
done

command -v openssl >/dev/null || { echo "$0: openssl not found" >&2; exit 1; }
umask 077
mkdir -p "$out"
work="$(mktemp -d)"
trap 'rm -rf "$work"' EXIT

newkey() {
    openssl genpkey -algorithm EC -pkeyopt ec_paramgen_curve:P-256 -out "$1" 2>/dev/null
}

if [ ! -s "$out/ca.pem" ] || [ ! -s "$out/ca-key.pem" ]; then
    newkey "$out/ca-key.pem"
    openssl req -x509 -new -key "$out/ca-key.pem" -sha256 -days "$days" -subj "/O=vtrack/CN=vtrack fleet CA" \
        -addext "basicConstraints=critical,CA:TRUE" -addext "keyUsage=critical,keyCertSign,cRLSign" \
        -out "$out/ca.pem"
fi

# issue NAME CN EXTENDED_KEY_USAGE [SUBJECT_ALT_NAME]
issue() {
    local dir="$out/$1"
    mkdir -p "$dir"
    newkey "$dir/key.pem"
    {
        echo "basicConstraints=critical,CA:FALSE"
        echo "keyUsage=critical,digitalSignature"
        echo "extendedKeyUsage=$3"
        [ -z "${4:-}" ] || echo "subjectAltName=$4"
    } >"$work/ext.cnf"
    openssl req -new -key "$dir/key.pem" -subj "/O=vtrack/CN=$2" -out "$work/req.csr"
    openssl x509 -req -in "$work/req.csr" -CA "$out/ca.pem" -CAkey "$out/ca-key.pem" -set_serial "0x$(openssl rand -hex 16)" \
        -days "$days" -sha256 -extfile "$work/ext.cnf" -out "$dir/cert.pem" 2>/dev/null
    chmod 644 "$dir/cert.pem"
}

san="DNS:localhost,IP:127.0.0.1,IP:::1"
for host in "${hosts[@]}"; do
    if [[ "$host" =~ ^[0-9.]+$ || "$host" == *:* ]]; then san+=",IP:$host"; else san+=",DNS:$host"; fi
done
issue router vtrack-router "serverAuth,clientAuth" "$san"
issue ground-station ground-station "clientAuth"
for id in "$@"; do
    issue "$id" "$id" "clientAuth"
done
chmod 644 "$out/ca.pem"
echo "certificates for router, ground-station and $* written to $out"
