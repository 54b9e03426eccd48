#!/usr/bin/env bash
# Makes a lab's certificates for Zenoh over mutual TLS (docs/security.md):
# a certificate authority, the router's certificate (with the names and
# addresses clients reach it by) and one client certificate per identity,
# the identity being the certificate's common name (CN), which the
# router's access-control list matches.
#
#   scripts/lab-certs.sh OUT_DIR [ROUTER_NAMES] [IDENTITY...]
#   scripts/lab-certs.sh certs "IP:192.168.1.10,DNS:lab-router" robot lab
#
# ROUTER_NAMES defaults to "IP:127.0.0.1,DNS:localhost"; identities default
# to "robot lab". Keys are ECDSA P-256 in PKCS#8; an existing CA in OUT_DIR
# is reused, so more identities can be added later. Keep ca-key.pem off the
# robot and lab PCs.
set -euo pipefail
out=${1:?usage: lab-certs.sh OUT_DIR [ROUTER_NAMES] [IDENTITY...]}
router_names=${2:-IP:127.0.0.1,DNS:localhost}
shift $(( $# >= 2 ? 2 : $# ))
identities=("$@")
[ ${#identities[@]} -gt 0 ] || identities=(robot lab)
for id in "${identities[@]}"; do
    case "$id" in
        router|ca) echo "lab-certs.sh: identity \"$id\" is reserved" >&2; exit 1 ;;
        *[!A-Za-z0-9_-]*|"") echo "lab-certs.sh: identity \"$id\": use letters, digits, - and _" >&2; exit 1 ;;
    esac
done
command -v openssl >/dev/null || { echo "lab-certs.sh: openssl not found (apt install openssl)" >&2; exit 1; }
mkdir -p "$out"
cd "$out"

new_key() { openssl genpkey -algorithm EC -pkeyopt ec_paramgen_curve:P-256 -out "$1" 2>/dev/null; chmod 600 "$1"; }

if [ ! -f ca.pem ]; then
    new_key ca-key.pem
    openssl req -x509 -new -key ca-key.pem -sha256 -days 3650 -subj "/CN=handful lab CA" \
        -addext "basicConstraints=critical,CA:TRUE" \
        -addext "keyUsage=critical,keyCertSign,cRLSign" -out ca.pem
fi

# sign NAME USAGE [SUBJECT_ALT_NAMES]
sign() {
    new_key "$1-key.pem"
    openssl req -new -key "$1-key.pem" -subj "/CN=$1" -out "$1.csr" 2>/dev/null
    {
        echo "basicConstraints=critical,CA:FALSE"
        echo "keyUsage=critical,digitalSignature"
        echo "extendedKeyUsage=$2"
        if [ -n "${3:-}" ]; then echo "subjectAltName=$3"; fi
    } > "$1.ext"
    if ! openssl x509 -req -in "$1.csr" -CA ca.pem -CAkey ca-key.pem -CAcreateserial -days 825 \
        -sha256 -extfile "$1.ext" -out "$1.pem" 2>"$1.err"; then
        echo "lab-certs.sh: signing $1 failed (names: ${3:-none}):" >&2
        cat "$1.err" >&2
        exit 1
    fi
    rm -f "$1.err"
    rm -f "$1.csr" "$1.ext"
}

sign router serverAuth,clientAuth "$router_names"
for id in "${identities[@]}"; do
    sign "$id" clientAuth
done
openssl verify -CAfile ca.pem router.pem "${identities[@]/%/.pem}" >/dev/null
echo "certificates in $out: ca.pem, router.pem, ${identities[*]/%/.pem}"
