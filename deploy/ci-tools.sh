#!/usr/bin/env bash
# Install the tools the tests need when they are missing: promtool and prometheus (Debian's
# "prometheus" package), amtool (Debian's "prometheus-alertmanager") and systemd-analyze (Debian's
# "systemd") for tests/deploy, socat (Debian's "socat") for the Modbus RTU tests over a pty pair
# (tests/drivers/test_modbus_rtu.py). Does nothing when all are
# present, so .ci/run can call it on every run:  bash deploy/ci-tools.sh
# Needs root and apt-get for an install; says what is missing and fails otherwise.
set -euo pipefail

declare -A PACKAGE_OF=([promtool]=prometheus [prometheus]=prometheus [amtool]=prometheus-alertmanager
                       [systemd-analyze]=systemd [socat]=socat)
missing=()
for tool in promtool prometheus amtool systemd-analyze socat; do
    command -v "$tool" >/dev/null || missing+=("${PACKAGE_OF[$tool]}")
done
if [[ ${#missing[@]} -eq 0 ]]; then
    echo "ci-tools: promtool, prometheus, amtool, systemd-analyze and socat present"
    exit 0
fi
mapfile -t packages < <(printf '%s\n' "${missing[@]}" | sort -u)
if [[ $(id -u) -ne 0 ]] || ! command -v apt-get >/dev/null; then
    echo "ci-tools: missing packages ${packages[*]} and cannot apt-get install them (not root or no apt-get)" >&2
    exit 1
fi
echo "ci-tools: installing ${packages[*]}"
export DEBIAN_FRONTEND=noninteractive
apt-get update -q >/dev/null
# no recommends: the exporters and the web console are not needed; the package's own service is
# never started here (no systemd as PID 1 in CI; policy-rc.d denies it in containers)
apt-get install -y -q --no-install-recommends "${packages[@]}" >/dev/null
for tool in promtool prometheus amtool systemd-analyze socat; do
    command -v "$tool" >/dev/null || { echo "ci-tools: $tool still missing after the install" >&2; exit 1; }
done
echo "ci-tools: $(promtool --version 2>&1 | head -1)"
