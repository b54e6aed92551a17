#!/usr/bin/env bash
# A lab's certificates for condex's TLS links (the zenoh bridge and the ROS 2 link), with
# openssl: one CA for the lab, and a certificate signed by it for each machine.
#
#   scripts/certs/make-lab-certs.sh DIR [NAME[:HOST,...]]...
#
# DIR/ca.pem and DIR/ca.key: the lab's CA (made once; kept if present). Keep ca.key off the
# robot PC: it signs every machine's certificate. For each NAME: DIR/NAME.pem and
# DIR/NAME.key, valid for 825 days, for the host names and IP addresses given (default:
# localhost and 127.0.0.1). A peer connecting to `tls/HOST:PORT` checks that HOST is one of
# them. Example: make-lab-certs.sh certs cell0:robot-pc.lab,10.0.0.5 planner:gpu.lab
#
# `--expired NAME` makes NAME's certificate already expired (for tests).
set -euo pipefail
# Keys are readable by their owner alone from the moment they are written.
umask 077
# Runs a command quietly; on failure, shows what it said and stops.
quiet() {
  local err
  err=$(mktemp)
  if ! "$@" 2>"$err" >/dev/null; then
    echo "make-lab-certs.sh: $1 failed:" >&2
    cat "$err" >&2
    rm -f "$err"
    exit 1
  fi
  rm -f "$err"
}
dir=${1:?usage: make-lab-certs.sh DIR [NAME[:HOST,...]]... [--expired NAME]}
shift
mkdir -p "$dir"
cd "$dir"
expired=""
names=()
while [ $# -gt 0 ]; do
  case "$1" in
    --expired) expired=${2:?--expired NAME}; names+=("$2"); shift 2 ;;
    *) names+=("$1"); shift ;;
  esac
done
if [ ! -f ca.pem ]; then
  quiet openssl req -x509 -newkey ec -pkeyopt ec_paramgen_curve:P-256 -nodes -keyout ca.key -out ca.pem \
    -days 3650 -subj "/CN=condex lab CA" \
    -addext "basicConstraints=critical,CA:TRUE" -addext "keyUsage=critical,keyCertSign,cRLSign"
  chmod 644 ca.pem
elif [ ! -f ca.key ]; then
  echo "make-lab-certs.sh: $dir/ca.pem is here but not ca.key: sign on the machine that keeps the CA's key" >&2
  exit 1
fi
cat > .ca.cnf <<'CNF'
[ ca ]
default_ca = lab
[ lab ]
dir = .
database = .ca-index.txt
new_certs_dir = .issued
serial = .ca-serial
default_md = sha256
policy = any
copy_extensions = copy
unique_subject = no
[ any ]
commonName = supplied
CNF
mkdir -p .issued
[ -f .ca-index.txt ] || touch .ca-index.txt
[ -f .ca-serial ] || openssl rand -hex 8 > .ca-serial
for spec in "${names[@]}"; do
  name=${spec%%:*}
  if [[ ! $name =~ ^[A-Za-z0-9][A-Za-z0-9_.-]*$ ]]; then
    echo "make-lab-certs.sh: $name: a name is letters, digits, '.', '_' and '-'" >&2
    exit 1
  fi
  hosts="localhost,127.0.0.1"
  [ "$spec" != "$name" ] && hosts=${spec#*:}
  if [ -z "$hosts" ]; then
    echo "make-lab-certs.sh: $spec: give the host names or addresses after ':'" >&2
    exit 1
  fi
  san=""
  IFS=, read -ra parts <<< "$hosts"
  for h in "${parts[@]}"; do
    if [[ $h =~ ^[0-9.]+$ || $h == *:* ]]; then san+="IP:$h,"; else san+="DNS:$h,"; fi
  done
  quiet openssl req -newkey ec -pkeyopt ec_paramgen_curve:P-256 -nodes -keyout "$name.key" -out "$name.csr" \
    -subj "/CN=$name" -addext "subjectAltName=${san%,}"
  if [ "$name" = "$expired" ]; then
    dates=(-startdate 20200101000000Z -enddate 20200102000000Z)
  else
    dates=(-days 825)
  fi
  quiet openssl ca -batch -notext -config .ca.cnf -cert ca.pem -keyfile ca.key -in "$name.csr" -out "$name.pem" "${dates[@]}"
  rm -f "$name.csr"
  chmod 644 "$name.pem"
  echo "$dir/$name.pem ($hosts), key $dir/$name.key"
done
