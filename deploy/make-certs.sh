#!/bin/sh
# Make a lab CA and one certificate per host with the openssl CLI (deploy/README.md, step 1).
#
#   deploy/make-certs.sh OUT_DIR HOST[=DNS_OR_IP,...] ...
#
# OUT_DIR/ca.crt, ca.key          the lab CA (keep ca.key offline; it signs every host)
# OUT_DIR/<host>.crt, <host>.key  a certificate whose common name is <host> (the ACL subject
#                                 in router.json5) and whose subjectAltNames are the names
#                                 after '=' (the router's must include the address clients
#                                 connect to, e.g. router=lab.example,10.0.0.2)
# An existing CA in OUT_DIR is reused, so hosts can be added later. Certificates are valid
# for PROPID_CERT_DAYS days (default 825); PROPID_CERT_DAYS=-1 makes an already expired one
# (for tests of the refusal).
set -eu

if [ "$#" -lt 2 ]; then
  echo "usage: $0 OUT_DIR HOST[=SAN,...] ..." >&2
  exit 2
fi
command -v openssl >/dev/null 2>&1 || { echo "$0: error: the openssl CLI is needed" >&2; exit 2; }

out=$1
shift
days=${PROPID_CERT_DAYS:-825}
mkdir -p "$out"
umask 077

if [ ! -f "$out/ca.key" ]; then
  openssl req -x509 -newkey ec -pkeyopt ec_paramgen_curve:P-256 -nodes -sha256 \
    -days 3650 -subj "/CN=propid lab CA" \
    -addext "basicConstraints=critical,CA:TRUE" \
    -addext "keyUsage=critical,keyCertSign,cRLSign" \
    -keyout "$out/ca.key" -out "$out/ca.crt" 2>/dev/null
fi

for spec in "$@"; do
  host=${spec%%=*}
  sans=$host
  [ "$spec" != "$host" ] && sans=${spec#*=}
  san=""
  old_ifs=$IFS
  IFS=,
  for name in $sans; do
    case $name in
      *[!0-9.]*) entry="DNS:$name" ;;
      *) entry="IP:$name" ;;
    esac
    san="${san:+$san,}$entry"
  done
  IFS=$old_ifs
  ext="$out/$host.ext"
  printf '%s\n' "basicConstraints=critical,CA:FALSE" \
    "keyUsage=critical,digitalSignature,keyEncipherment" \
    "extendedKeyUsage=serverAuth,clientAuth" \
    "subjectAltName=$san" >"$ext"
  openssl req -newkey ec -pkeyopt ec_paramgen_curve:P-256 -nodes -sha256 \
    -subj "/CN=$host" -keyout "$out/$host.key" -out "$out/$host.csr" 2>/dev/null
  # (a negative -days gives a certificate that expired that many days ago: tests only)
  openssl x509 -req -in "$out/$host.csr" -CA "$out/ca.crt" -CAkey "$out/ca.key" \
    -set_serial "0x$(openssl rand -hex 8)" -sha256 -extfile "$ext" -days "$days" \
    -out "$out/$host.crt" 2>/dev/null
  rm -f "$out/$host.csr" "$ext"
  echo "$out/$host.crt ($sans)"
done
