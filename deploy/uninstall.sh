#!/usr/bin/env bash
# Remove what deploy/install.sh installed. Keeps the configuration (/etc/rtmd), the run records
# (/var/lib/rtmd) and the rtmd user unless --purge: records are the plant's history.
#
#   deploy/uninstall.sh [--prefix DIR] [--dry-run] [--purge]
#
# Every instance (rtmd@NAME) is disabled with the main unit; a live daemon is stopped first
# (SIGTERM: heaters off, records flushed).
set -euo pipefail

PREFIX="/"
DRY=0
PURGE=0
SERVICE_USER="rtmd"

die() { echo "uninstall: error: $*" >&2; exit 2; }
say() { echo "uninstall: $*"; }

while [[ $# -gt 0 ]]; do
    case "$1" in
        --prefix) [[ $# -ge 2 ]] || die "--prefix needs a directory"; PREFIX="$2"; shift 2 ;;
        --dry-run) DRY=1; shift ;;
        --purge) PURGE=1; shift ;;
        -h|--help) sed -n '2,/^set -euo/p' "${BASH_SOURCE[0]}" | sed '$d; s/^# \{0,1\}//'; exit 0 ;;
        *) die "unknown option $1 (see --help)" ;;
    esac
done
[[ "$PREFIX" == /* ]] || die "--prefix must be an absolute path, got '$PREFIX'"
PREFIX="${PREFIX%/}"
if [[ $DRY -eq 0 && -z "$PREFIX" && $(id -u) -ne 0 ]]; then die "uninstalling from / needs root (or use --prefix)"; fi

UNITDIR="$PREFIX/etc/systemd/system"
LIVE=0
if [[ -z "$PREFIX" && -d /run/systemd/system ]]; then LIVE=1; fi

run() { if [[ $DRY -eq 1 ]]; then echo "would run: $*"; else "$@"; fi; }
remove() {  # remove PATH...: files or trees, reporting each one that existed
    local p
    for p in "$@"; do
        if [[ -e "$p" || -L "$p" ]]; then
            run rm -rf -- "$p"
            [[ $DRY -eq 1 ]] || say "removed $p"
        fi
    done
}

# ---- units: stop (live system), disable, remove ---------------------------------------------
shopt -s nullglob
units=()
for link in "$UNITDIR"/multi-user.target.wants/rtmd.service "$UNITDIR"/multi-user.target.wants/rtmd@*.service; do
    if [[ -L "$link" ]]; then units+=("$(basename "$link")"); fi
done
for u in "${units[@]}"; do
    if [[ $LIVE -eq 1 ]]; then
        run systemctl stop "$u"
        run systemctl disable "$u"
    else
        run systemctl --root="${PREFIX:-/}" disable "$u"
    fi
done
remove "$UNITDIR/rtmd.service" "$UNITDIR/rtmd@.service" "$UNITDIR"/rtmd.service.d "$UNITDIR"/rtmd@*.service.d
remove "$PREFIX/etc/systemd/network/80-rtmd-can0.network" "$PREFIX/etc/systemd/network/80-rtmd-vcan0.netdev" \
       "$PREFIX/etc/systemd/network/80-rtmd-vcan0.network"
if [[ $LIVE -eq 1 ]]; then run systemctl daemon-reload; fi

# ---- the venv and shared files --------------------------------------------------------------
remove "$PREFIX/opt/rtmd"

# ---- configuration, records, user: only with --purge ------------------------------------------
if [[ $PURGE -eq 1 ]]; then
    remove "$PREFIX/etc/rtmd" "$PREFIX/var/lib/rtmd" "$PREFIX/etc/sysusers.d/rtmd.conf"
    if [[ -z "$PREFIX" ]]; then
        if getent passwd "$SERVICE_USER" >/dev/null; then run userdel "$SERVICE_USER"; fi
    elif [[ -f "$PREFIX/etc/passwd" ]] && grep -q "^$SERVICE_USER:" "$PREFIX/etc/passwd"; then
        run userdel --prefix "$PREFIX" "$SERVICE_USER"
    fi
    if [[ -z "$PREFIX" ]]; then
        if getent group "$SERVICE_USER" >/dev/null; then run groupdel "$SERVICE_USER"; fi
    elif [[ -f "$PREFIX/etc/group" ]] && grep -q "^$SERVICE_USER:" "$PREFIX/etc/group"; then
        run groupdel --prefix "$PREFIX" "$SERVICE_USER"
    fi
else
    for keep in "$PREFIX/etc/rtmd" "$PREFIX/var/lib/rtmd"; do
        if [[ -e "$keep" ]]; then say "kept $keep (--purge removes it)"; fi
    done
fi
if [[ $DRY -eq 1 ]]; then say "dry run: nothing was changed"; else say "done"; fi
