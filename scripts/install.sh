#!/bin/sh
# Install navd on a robot in one command: `sudo scripts/install.sh` (from a checkout of this repository).
#
# Creates the navd user and the navd-operators group (systemd-sysusers), copies the code to the
# prefix and installs it into a venv there, writes /etc/navd (config, maps, a users file with fresh
# passwords and one password file per user), the hardened units, a drop-in allowing the configured
# serial ports, runs `navd check-config`, then enables and starts navd.service.
# Never overwrites an edited config or users file (a new config goes beside it as navd.toml.new).
#
#   --root DIR     install into DIR as the filesystem root (a package build, or a test); implies --no-start
#   --prefix DIR   where the code goes (default /opt/navd)
#   --venv DIR     use this existing venv instead of creating PREFIX/.venv (e.g. the checkout's .venv)
#   --no-start     do not run systemctl
#   --sim          also install navd-sim.service and use configs/sim.toml (a rig without hardware)
set -eu

ROOT=""
PREFIX=/opt/navd
VENV=""
START=1
SIM=0
PYTHON=${PYTHON:-python3.11}
while [ $# -gt 0 ]; do
    case "$1" in
        --root) ROOT=${2%/}; START=0; shift 2 ;;
        --prefix) PREFIX=${2%/}; shift 2 ;;
        --venv) VENV=${2%/}; shift 2 ;;
        --no-start) START=0; shift ;;
        --sim) SIM=1; shift ;;
        -h|--help) sed -n '2,16p' "$0"; exit 0 ;;
        *) echo "install.sh: unknown option $1 (see --help)" >&2; exit 2 ;;
    esac
done
SRC=$(cd "$(dirname "$0")/.." && pwd)
ETC="$ROOT/etc/navd"
UNITS="$ROOT/etc/systemd/system"
say() { echo "install.sh: $*"; }

if [ -z "$ROOT" ] && [ "$(id -u)" != 0 ]; then
    echo "install.sh: run as root (sudo), or give --root DIR" >&2
    exit 2
fi

# 1. user and groups: navd (the service, in dialout for the serial ports), navd-operators (may read
#    the operators' password files).
mkdir -p "$ROOT/etc" "$ROOT/usr/lib/sysusers.d"
cat > "$ROOT/usr/lib/sysusers.d/navd.conf" <<'EOF'
g navd -
u navd -:navd "navd navigation daemon" /var/lib/navd /usr/sbin/nologin
g navd-operators -
m navd dialout
EOF
if command -v systemd-sysusers > /dev/null; then
    [ -n "$ROOT" ] && touch "$ROOT/etc/passwd" "$ROOT/etc/group"
    systemd-sysusers ${ROOT:+--root="$ROOT"} "$ROOT/usr/lib/sysusers.d/navd.conf"
elif [ -z "$ROOT" ]; then
    getent group navd > /dev/null || groupadd --system navd
    getent passwd navd > /dev/null || useradd --system --gid navd --groups dialout --home-dir /var/lib/navd \
        --shell /usr/sbin/nologin navd
    getent group navd-operators > /dev/null || groupadd --system navd-operators
else
    say "no systemd-sysusers: users not created under $ROOT"
fi
gid() {   # a group's id in the target root (names of the host may differ)
    awk -F: -v g="$1" '$1 == g { print $3 }' "$ROOT/etc/group"
}
give() {  # give OWNER FILE...: chown; into a --root tree whose ids this system cannot map (a user
          # namespace, a build chroot) a failure is a warning: the package's installer owns them later
    if [ -z "$ROOT" ]; then chown "$@"; return; fi
    chown "$@" 2>/dev/null || say "could not chown $1 under $ROOT (ids not mapped here); set ownership when installing"
}
own() {   # own MODE GROUP FILE...: root-owned, group GROUP
    mode=$1; group=$2; shift 2
    chmod "$mode" "$@"
    if [ "$(id -u)" = 0 ] && [ -n "$(gid "$group")" ]; then give "0:$(gid "$group")" "$@"; fi
}

# 2. the code and its venv
if [ "$SRC" != "$ROOT$PREFIX" ]; then
    mkdir -p "$ROOT$PREFIX"
    (cd "$SRC" && tar cf - --exclude=.venv --exclude=out --exclude=__pycache__ --exclude='*.egg-info' \
        --exclude=.git --exclude=.pytest_cache .) | (cd "$ROOT$PREFIX" && tar xf -)
fi
if [ -z "$VENV" ]; then
    VENV="$PREFIX/.venv"
    say "creating $VENV (pip install; this takes a while)"
    "$PYTHON" -m venv "$ROOT$VENV"
    "$ROOT$VENV/bin/pip" install --quiet "$ROOT$PREFIX"
    BIN="$ROOT$VENV/bin"
else
    BIN="$VENV/bin"     # an existing venv, used where it is
fi

# 3. /etc/navd: config, maps, users file and password files
CONFIG=navd.toml
[ "$SIM" = 1 ] && CONFIG=sim.toml
mkdir -p "$ETC/maps" "$ETC/passwords"
cp -R "$SRC/configs/maps/." "$ETC/maps/"
if [ -e "$ETC/navd.toml" ] && ! cmp -s "$SRC/configs/$CONFIG" "$ETC/navd.toml"; then
    cp "$SRC/configs/$CONFIG" "$ETC/navd.toml.new"
    say "kept your $ETC/navd.toml; the shipped one is navd.toml.new"
else
    cp "$SRC/configs/$CONFIG" "$ETC/navd.toml"
fi
if [ ! -e "$ETC/users.txt" ]; then
    umask 077
    : > "$ETC/users.txt"
    for user in op safety viewer sim; do
        pw=$(od -An -N18 -tx1 /dev/urandom | tr -d ' \n')
        echo "$user:$pw" >> "$ETC/users.txt"
        echo "$pw" > "$ETC/passwords/$user"
    done
    umask 022
    say "wrote $ETC/users.txt with fresh passwords for op, safety, viewer, sim ($ETC/passwords/USER)"
fi
own 0640 navd "$ETC/users.txt" "$ETC/navd.toml"
own 0750 navd "$ETC" "$ETC/passwords"
for f in "$ETC"/passwords/*; do
    case "$(basename "$f")" in sim) own 0640 navd "$f" ;; *) own 0640 navd-operators "$f" ;; esac
done
chmod -R u=rwX,g=rX,o= "$ETC/maps"
if [ "$(id -u)" = 0 ] && [ -n "$(gid navd)" ]; then give -R "0:$(gid navd)" "$ETC/maps"; fi

# 4. the units, the code's path filled in, and a drop-in allowing the configured serial ports
mkdir -p "$UNITS/navd.service.d"
for unit in navd.service navd-sim.service; do
    [ "$unit" = navd-sim.service ] && [ "$SIM" = 0 ] && continue
    sed -e "s|/opt/navd/.venv/bin|@BIN@|g" -e "s|/opt/navd|$PREFIX|g" -e "s|@BIN@|$VENV/bin|g" \
        "$SRC/systemd/$unit" > "$UNITS/$unit"
    chmod 0644 "$UNITS/$unit"
done
"$BIN/python" - "$ETC/navd.toml" > "$UNITS/navd.service.d/serial-ports.conf" <<'EOF'
import sys
from navd import config as C
cfg = C.load(sys.argv[1])
print("# written by scripts/install.sh: the serial ports of /etc/navd/navd.toml")
print("[Service]")
for dev in (cfg.drivers.p2os, cfg.drivers.lms200):
    if cfg.drivers.enabled and dev is not None and dev.port:
        print(f"DeviceAllow={dev.port} rw")
EOF
chmod 0644 "$UNITS/navd.service.d/serial-ports.conf"

# 5. the config must load (map, users file, roles) before the service may start
"$BIN/navd" check-config --config "$ETC/navd.toml"

if [ "$START" = 1 ] && command -v systemctl > /dev/null; then
    systemctl daemon-reload
    systemctl enable --now navd.service
    if [ "$SIM" = 1 ]; then systemctl enable --now navd-sim.service; fi
    say "started: journalctl -u navd -f   (warnings only: journalctl -p warning -u navd)"
else
    say "installed under ${ROOT:-/}; start with: systemctl daemon-reload && systemctl enable --now navd"
fi
