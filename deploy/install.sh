#!/usr/bin/env bash
# Install rtmd on the mold PC: system user, venv under /opt/rtmd, config from the example if
# none, hardened systemd unit enabled (not started). Idempotent: a second run changes nothing
# and says so; an upgrade reinstalls the venv when the source changed.
#
#   deploy/install.sh [--prefix DIR] [--dry-run] [--instance NAME] [--fieldbus-subnet CIDR]...
#                     [--serial-device DEV] [--metrics-port N] [--can] [--vcan] [--no-enable]
#                     [--python PY] [--pip-args ARGS] [--src DIR] [--opcua]
#
# --prefix DIR          install under DIR instead of / (tests, image builds): nothing outside DIR
#                       is touched, systemd is not reloaded, ownership is left to the caller
# --dry-run             print every action, change nothing
# --instance NAME       rtmd@NAME.service with /etc/rtmd/NAME.toml (one daemon per mold)
# --fieldbus-subnet C   allow the daemon's IP traffic to the I/O station's subnet (Modbus TCP);
#                       repeatable; without it only loopback is reachable
# --serial-device DEV   allow this serial adapter (Modbus RTU backend) and nothing else
# --metrics-port N      the exporter's port in a new config (default 9810; one per instance)
# --can                 bring up can0 at the station's 500 kbit/s with systemd-networkd
# --vcan                create vcan0 for the HIL bench (systemd-networkd)
# --no-enable           install the unit without enabling it
# --python PY           interpreter for the venv (>= 3.11, default python3)
# --pip-args ARGS       extra pip install arguments (e.g. "--no-index --find-links /media/wheels")
# --src DIR             the rtmd source tree (default: this script's repository)
# --opcua               install the OPC UA extra (rtmd[opcua]) and make the server's self-signed
#                       certificate in /etc/rtmd/opcua if there is none (docs/opcua.md: users, config)
set -euo pipefail

HERE="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
SRC="$(cd "$HERE/.." && pwd)"
PREFIX="/"
DRY=0
INSTANCE=""
SUBNETS=()
SERIAL=""
METRICS_PORT=""
WANT_CAN=0
WANT_VCAN=0
ENABLE=1
EXTRA=""
PYTHON="python3"
PIP_ARGS=""
SERVICE_USER="rtmd"
DEFAULT_METRICS_PORT=9810

die() { echo "install: error: $*" >&2; exit 2; }
say() { echo "install: $*"; }

while [[ $# -gt 0 ]]; do
    case "$1" in
        --prefix) [[ $# -ge 2 ]] || die "--prefix needs a directory"; PREFIX="$2"; shift 2 ;;
        --dry-run) DRY=1; shift ;;
        --instance) [[ $# -ge 2 ]] || die "--instance needs a name"; INSTANCE="$2"; shift 2 ;;
        --fieldbus-subnet) [[ $# -ge 2 ]] || die "--fieldbus-subnet needs a CIDR"; SUBNETS+=("$2"); shift 2 ;;
        --serial-device) [[ $# -ge 2 ]] || die "--serial-device needs a device path"; SERIAL="$2"; shift 2 ;;
        --metrics-port) [[ $# -ge 2 ]] || die "--metrics-port needs a port"; METRICS_PORT="$2"; shift 2 ;;
        --can) WANT_CAN=1; shift ;;
        --vcan) WANT_VCAN=1; shift ;;
        --no-enable) ENABLE=0; shift ;;
        --python) [[ $# -ge 2 ]] || die "--python needs an interpreter"; PYTHON="$2"; shift 2 ;;
        --pip-args) [[ $# -ge 2 ]] || die "--pip-args needs a string"; PIP_ARGS="$2"; shift 2 ;;
        --opcua) EXTRA="[opcua]"; shift ;;
        --src) [[ $# -ge 2 ]] || die "--src needs a directory"; SRC="$(cd "$2" && pwd)"; shift 2 ;;
        -h|--help) sed -n '2,/^set -euo/p' "${BASH_SOURCE[0]}" | sed '$d; s/^# \{0,1\}//'; exit 0 ;;
        *) die "unknown option $1 (see --help)" ;;
    esac
done

# ---- validate everything before the first change -------------------------------------------
[[ "$PREFIX" == /* ]] || die "--prefix must be an absolute path, got '$PREFIX'"
PREFIX="${PREFIX%/}"          # "" for the real root
if [[ -n "$INSTANCE" && ! "$INSTANCE" =~ ^[A-Za-z0-9][A-Za-z0-9_-]{0,63}$ ]]; then
    die "--instance '$INSTANCE': use letters, digits, '-' and '_' (it names the config file and unit)"
fi
if [[ -n "$METRICS_PORT" ]] && ! [[ "$METRICS_PORT" =~ ^[0-9]+$ && "$METRICS_PORT" -ge 1 && "$METRICS_PORT" -le 65535 ]]; then
    die "--metrics-port '$METRICS_PORT' is not a TCP port 1..65535"
fi
if [[ -n "$SERIAL" && "$SERIAL" != /dev/* ]]; then
    die "--serial-device '$SERIAL' must be a device path under /dev (a /dev/serial/by-id/ name is stable)"
fi
for f in systemd/rtmd.service systemd/rtmd@.service systemd/rtmd-sysusers.conf \
         rtmd/data/config/example.toml pyproject.toml deploy/constraints.txt deploy/venv-finish.sh; do
    [[ -f "$SRC/$f" ]] || die "source tree $SRC has no $f (use --src)"
done
if [[ $DRY -eq 0 ]]; then
    command -v "$PYTHON" >/dev/null || die "--python '$PYTHON' not found"
    "$PYTHON" -c 'import sys; sys.exit(sys.version_info < (3, 11))' \
        || die "$PYTHON is $("$PYTHON" -V 2>&1); rtmd needs Python >= 3.11"
    if [[ ${#SUBNETS[@]} -gt 0 ]]; then
        "$PYTHON" - "${SUBNETS[@]}" <<'EOF' || die "bad --fieldbus-subnet"
import ipaddress, sys
for s in sys.argv[1:]:
    try:
        ipaddress.ip_network(s, strict=True)
    except ValueError as err:
        sys.exit(f"install: error: --fieldbus-subnet {s!r}: {err}")
EOF
    fi
    if [[ -z "$PREFIX" && $(id -u) -ne 0 ]]; then die "installing into / needs root (or use --prefix)"; fi
fi

if [[ -n "$INSTANCE" ]]; then
    UNIT="rtmd@$INSTANCE.service"; NAME="$INSTANCE"
    STATE="/var/lib/rtmd/$INSTANCE"; SOCKET="/run/rtmd/$INSTANCE/rtmd.sock"
else
    UNIT="rtmd.service"; NAME="rtmd"
    STATE="/var/lib/rtmd"; SOCKET="/run/rtmd/rtmd.sock"
fi
OPT="$PREFIX/opt/rtmd"
VENV="$OPT/venv"
ETC="$PREFIX/etc/rtmd"
CONFIG="$ETC/$NAME.toml"
UNITDIR="$PREFIX/etc/systemd/system"
DROPIN="$UNITDIR/$UNIT.d"
NETDIR="$PREFIX/etc/systemd/network"
SYSUSERS="$PREFIX/etc/sysusers.d/rtmd.conf"
TMPDIR_INSTALL="$(mktemp -d)"
trap 'rm -rf "$TMPDIR_INSTALL"' EXIT
CHANGED=0

run() {  # run a command, or print it in dry-run mode
    if [[ $DRY -eq 1 ]]; then echo "would run: $*"; else "$@"; fi
}

put() {  # put SRCFILE DEST MODE: install when the content or mode differs, report either way
    local src="$1" dest="$2" mode="$3"
    if [[ -f "$dest" ]] && cmp -s "$src" "$dest" && [[ "$(stat -c %a "$dest")" == "${mode#0}" ]]; then
        say "unchanged $dest"
        return
    fi
    CHANGED=1
    if [[ $DRY -eq 1 ]]; then echo "would write: $dest (mode $mode)"; return; fi
    install -D -m "$mode" "$src" "$dest"
    say "wrote $dest"
}

text() {  # text DEST MODE < content
    local tmp; tmp="$(mktemp "$TMPDIR_INSTALL/x.XXXXXX")"
    cat > "$tmp"
    put "$tmp" "$1" "$2"
}

# ---- 1. the service user (systemd-sysusers: works on a prefix root too) -------------------
put "$SRC/systemd/rtmd-sysusers.conf" "$SYSUSERS" 0644
user_exists() {
    if [[ -z "$PREFIX" ]]; then getent passwd "$SERVICE_USER" >/dev/null
    else [[ -f "$PREFIX/etc/passwd" ]] && grep -q "^$SERVICE_USER:" "$PREFIX/etc/passwd"; fi
}
if user_exists; then
    say "unchanged user $SERVICE_USER"
elif command -v systemd-sysusers >/dev/null; then
    CHANGED=1
    if [[ -z "$PREFIX" ]]; then run systemd-sysusers "$SYSUSERS"
    else run systemd-sysusers --root="$PREFIX" "$SYSUSERS"; fi
    [[ $DRY -eq 1 ]] || say "created user $SERVICE_USER"
elif [[ -z "$PREFIX" ]]; then
    CHANGED=1
    run useradd --system --user-group --home-dir /var/lib/rtmd --shell /usr/sbin/nologin \
        --comment "rtmd MPC temperature daemon" "$SERVICE_USER"
else
    die "systemd-sysusers is needed to create the user under --prefix"
fi

# ---- 2. the venv under /opt/rtmd (reinstalled only when the source or pip args changed) ----
# The daemon alone (no extras: no simulator, plots or GPL code), its dependencies pinned by
# deploy/constraints.txt so every mold PC runs the versions tested (deploy/freeze_constraints.py).
CONSTRAINTS="$SRC/deploy/constraints.txt"
digest() {
    (cd "$SRC" && find pyproject.toml deploy/constraints.txt deploy/venv-finish.sh rtmd drivers -type f ! -name '*.pyc' ! -path '*/__pycache__/*' -print0 \
        | LC_ALL=C sort -z | xargs -0 sha256sum; echo "pip-args: $PIP_ARGS"; echo "extra: $EXTRA") | sha256sum | cut -d' ' -f1
}
WANT_DIGEST="$(digest)"
STAMP="$VENV/.rtmd-source-digest"
if [[ -x "$VENV/bin/rtmd" && -f "$STAMP" && "$(cat "$STAMP")" == "$WANT_DIGEST" ]]; then
    say "unchanged $VENV (source digest ${WANT_DIGEST:0:12})"
else
    CHANGED=1
    [[ -x "$VENV/bin/python" ]] || run "$PYTHON" -m venv "$VENV"
    # deploy/venv-finish.sh removed the installer after the last install: put it back for this one
    if [[ $DRY -eq 1 ]] || "$VENV/bin/python" -m pip --version >/dev/null 2>&1; then :
    else run "$VENV/bin/python" -m ensurepip --default-pip >/dev/null; fi
    # shellcheck disable=SC2086  # PIP_ARGS is a list of words on purpose
    run "$VENV/bin/python" -m pip install --quiet --disable-pip-version-check --no-compile -c "$CONSTRAINTS" \
        $PIP_ARGS "$SRC$EXTRA"
    # bytecode for what the daemon imports, no test suites of numpy/scipy (deploy/venv-finish.sh);
    # best effort: an install without the dependencies (--pip-args --no-deps) cannot import them
    if [[ $DRY -eq 1 ]]; then echo "would run: $SRC/deploy/venv-finish.sh $VENV"
    elif ! bash "$SRC/deploy/venv-finish.sh" "$VENV" 2>"$TMPDIR_INSTALL/finish.err"; then
        say "warning: could not byte-compile the daemon's imports: $(tail -1 "$TMPDIR_INSTALL/finish.err")"
    fi
    if [[ $DRY -eq 1 ]]; then echo "would write: $STAMP"; else echo "$WANT_DIGEST" > "$STAMP"; say "installed rtmd into $VENV"; fi
fi

# ---- 3. shared files: docs the unit points at, Prometheus and Grafana assets --------------
for doc in deployment.md hil-bench.md operation.md; do
    if [[ -f "$SRC/docs/$doc" ]]; then put "$SRC/docs/$doc" "$OPT/share/doc/$doc" 0644; fi
done
for f in prometheus/prometheus.yml prometheus/rtmd-alerts.yml prometheus/rtmd-alerts.test.yml \
         prometheus/alertmanager.yml \
         grafana/rtmd-dashboard.json grafana/provisioning/datasources/rtmd.yaml \
         grafana/provisioning/dashboards/rtmd.yaml; do
    if [[ -f "$SRC/deploy/$f" ]]; then put "$SRC/deploy/$f" "$OPT/share/$f" 0644; fi
done

# ---- 4. the configuration: from the example if there is none, never overwritten ------------
if [[ -f "$CONFIG" ]]; then
    say "kept existing $CONFIG"
else
    CHANGED=1
    port="${METRICS_PORT:-$DEFAULT_METRICS_PORT}"
    tmp="$TMPDIR_INSTALL/config.toml"
    {
        echo "# Installed by deploy/install.sh from rtmd/data/config/example.toml for $UNIT."
        echo "# Set [station] to the mold's I/O station before heating (it starts on the simulated one)."
        echo "# systemd also forces state_directory and socket_path to these paths (see the unit)."
        sed -e "s|^socket_path = \"rtmd.sock\".*|socket_path = \"$SOCKET\"|" \
            -e "s|^\[service\]\$|[service]\nstate_directory = \"$STATE\"|" \
            -e "s|^port = $DEFAULT_METRICS_PORT\$|port = $port|" \
            "$SRC/rtmd/data/config/example.toml"
    } > "$tmp"
    grep -q "^socket_path = \"$SOCKET\"" "$tmp" && grep -q "^state_directory = \"$STATE\"" "$tmp" \
        && grep -q "^port = $port\$" "$tmp" \
        || die "the example config no longer has the [service], socket_path or port lines this script edits"
    if [[ $DRY -eq 1 ]]; then echo "would write: $CONFIG (mode 0640, from the example)"
    else install -D -m 0640 "$tmp" "$CONFIG"; say "wrote $CONFIG from the example"; fi
fi

# ---- 4b. the OPC UA server's certificate (--opcua): made once, never replaced ----------------
if [[ -n "$EXTRA" ]]; then
    PKI="$ETC/opcua"
    if [[ -f "$PKI/cert.pem" && -f "$PKI/key.pem" ]]; then
        say "kept existing $PKI/cert.pem"
    else
        CHANGED=1
        run "$VENV/bin/rtmd" opcua make-cert "$PKI" --host localhost --host 127.0.0.1 --host "$(hostname)"
        if [[ -z "$PREFIX" ]]; then run chown root:"$SERVICE_USER" "$PKI/key.pem"; run chmod 0640 "$PKI/key.pem"; fi
    fi
fi

# ---- 5. units and site drop-ins ------------------------------------------------------------
put "$SRC/systemd/rtmd.service" "$UNITDIR/rtmd.service" 0644
put "$SRC/systemd/rtmd@.service" "$UNITDIR/rtmd@.service" 0644
if [[ ${#SUBNETS[@]} -gt 0 ]]; then
    {
        echo "# written by deploy/install.sh --fieldbus-subnet: the I/O station's network"
        echo "[Service]"
        for s in "${SUBNETS[@]}"; do echo "IPAddressAllow=$s"; done
    } | text "$DROPIN/fieldbus.conf" 0644
fi
if [[ -n "$SERIAL" ]]; then
    text "$DROPIN/serial.conf" 0644 <<EOF
# written by deploy/install.sh --serial-device: the Modbus RTU adapter, and no other device
[Service]
PrivateDevices=no
DevicePolicy=closed
DeviceAllow=$SERIAL rw
SupplementaryGroups=dialout
# the dialout group is not mapped into a private user namespace
PrivateUsers=no
EOF
fi

# ---- 6. CAN interfaces (systemd-networkd) ---------------------------------------------------
if [[ $WANT_CAN -eq 1 ]]; then put "$SRC/systemd/80-rtmd-can0.network" "$NETDIR/80-rtmd-can0.network" 0644; fi
if [[ $WANT_VCAN -eq 1 ]]; then
    put "$SRC/systemd/80-rtmd-vcan0.netdev" "$NETDIR/80-rtmd-vcan0.netdev" 0644
    put "$SRC/systemd/80-rtmd-vcan0.network" "$NETDIR/80-rtmd-vcan0.network" 0644
fi

# ---- 7. systemd: reload on a live system, enable ----------------------------------------------
LIVE=0
if [[ -z "$PREFIX" && -d /run/systemd/system ]]; then LIVE=1; fi
if [[ $LIVE -eq 1 && $CHANGED -eq 1 ]]; then
    run systemctl daemon-reload
    if [[ $WANT_CAN -eq 1 || $WANT_VCAN -eq 1 ]]; then run networkctl reload; fi
fi
if [[ $ENABLE -eq 1 ]]; then
    WANTS="$UNITDIR/multi-user.target.wants/$UNIT"
    if [[ -L "$WANTS" ]]; then
        say "unchanged: $UNIT enabled"
    else
        CHANGED=1
        if [[ $LIVE -eq 1 ]]; then run systemctl enable "$UNIT"
        else run systemctl --root="${PREFIX:-/}" enable "$UNIT"; fi
    fi
fi

# ---- 8. ownership and a check of the config with the installed daemon -----------------------
if [[ -z "$PREFIX" ]]; then
    # the directory stays 0755 root:root (ConfigurationDirectory=); the file is readable by the group
    run chown root:"$SERVICE_USER" "$CONFIG"
    run "$VENV/bin/rtmd" check-config "$CONFIG"
else
    say "prefix install: ownership (root:$SERVICE_USER on $CONFIG) left to the caller"
fi

if [[ $DRY -eq 1 ]]; then
    say "dry run: nothing was changed"
elif [[ $CHANGED -eq 0 ]]; then
    say "nothing to do: rtmd is installed as asked"
else
    say "done; start with: systemctl start $UNIT   (status: rtmd ctl --socket $SOCKET status)"
fi
