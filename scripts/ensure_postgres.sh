#!/usr/bin/env bash
# Make a PostgreSQL server reachable on 127.0.0.1:5432 (trust auth, database "test") and print its URL.
# Uses the one these machines run when it is there; otherwise installs Debian's package and starts it.
set -euo pipefail
url="postgresql+psycopg://postgres@127.0.0.1:5432/test"
ready() { command -v pg_isready >/dev/null 2>&1 && pg_isready -q -h 127.0.0.1 -p 5432; }
if ready; then echo "$url"; exit 0; fi
if ! command -v pg_ctlcluster >/dev/null 2>&1; then
  echo "installing postgresql (Debian package)" >&2
  export DEBIAN_FRONTEND=noninteractive
  apt-get update -qq >&2
  apt-get install -y -qq postgresql >&2
fi
ver=$(ls /etc/postgresql 2>/dev/null | sort -V | tail -n 1)
if [ -z "$ver" ]; then
  ver=$(ls /usr/lib/postgresql | sort -V | tail -n 1)
  pg_createcluster "$ver" main >&2
fi
conf="/etc/postgresql/$ver/main"
# trust on loopback, like the machines that come with a server
if ! grep -q "skillmatch-ci" "$conf/pg_hba.conf"; then
  { echo "# skillmatch-ci"; echo "host all all 127.0.0.1/32 trust"; echo "host all all ::1/128 trust"; echo "local all all trust"; cat "$conf/pg_hba.conf"; } > "$conf/pg_hba.conf.new"
  mv "$conf/pg_hba.conf.new" "$conf/pg_hba.conf"
fi
pg_ctlcluster --skip-systemctl-redirect "$ver" main start >&2 || pg_ctlcluster --skip-systemctl-redirect "$ver" main restart >&2
for _ in $(seq 1 30); do ready && break; sleep 1; done
ready || { echo "PostgreSQL did not come up" >&2; exit 1; }
su postgres -c "psql -h 127.0.0.1 -tAc \"SELECT 1 FROM pg_database WHERE datname='test'\"" | grep -q 1 \
  || su postgres -c "createdb -h 127.0.0.1 test" >&2
echo "$url"
