#!/usr/bin/env bash
# Install the swarm stack on a companion computer (Raspberry Pi OS, Ubuntu, Jetson Linux).
#
#   sudo deploy/install.sh [--bundle DIR] [--prefix /opt/swarm] [--wheels DIR] [--skip-system]
#
# Creates a virtual environment with the package (Python 3.11+: PYTHON=python3.11 to choose
# the interpreter; --wheels DIR installs offline from wheels downloaded beforehand, see
# docs/field-guide.md), and (unless --skip-system) /usr/local/bin/swarm, a `swarm` service user
# in the dialout group (serial port to the autopilot), /etc/swarm/<vehicle> from a bundle
# (private keys readable by the service group only), and the systemd units, not enabled.
# --skip-system does only the virtual environment (CI runs it that way).
set -euo pipefail
here="$(cd "$(dirname "$0")/.." && pwd)"
prefix=/opt/swarm
bundle=""
wheels=""
skip_system=0
while [ $# -gt 0 ]; do
  case "$1" in
    --prefix) prefix="$2"; shift 2 ;;
    --bundle) bundle="$2"; shift 2 ;;
    --wheels) wheels="$(cd "$2" && pwd)"; shift 2 ;;
    --skip-system) skip_system=1; shift ;;
    -h|--help) sed -n '2,12p' "$0"; exit 0 ;;
    *) echo "install.sh: unknown option $1" >&2; exit 2 ;;
  esac
done
py="${PYTHON:-python3}"
"$py" -c 'import sys; assert sys.version_info >= (3, 11), "Python 3.11+ is needed"'
echo "== virtual environment in $prefix/venv"
mkdir -p "$prefix"
"$py" -m venv "$prefix/venv"
if [ -n "$wheels" ]; then  # offline: everything from the wheel folder, nothing from PyPI
  "$prefix/venv/bin/pip" install -q --no-index --find-links "$wheels" "$here[field]"
else
  "$prefix/venv/bin/pip" install -q --upgrade pip
  "$prefix/venv/bin/pip" install -q "$here[field]"
fi
"$prefix/venv/bin/swarm" --help > /dev/null
echo "   swarm installed: $prefix/venv/bin/swarm"
if [ "$skip_system" = 1 ]; then
  echo "== system steps skipped (--skip-system)"
  exit 0
fi
if [ "$(id -u)" != 0 ]; then echo "install.sh: the system steps need root (or --skip-system)" >&2; exit 1; fi
ln -sf "$prefix/venv/bin/swarm" /usr/local/bin/swarm
echo "== /usr/local/bin/swarm -> $prefix/venv/bin/swarm"
echo "== service user 'swarm' (dialout: serial access to the autopilot)"
id swarm > /dev/null 2>&1 || useradd --system --home /var/lib/swarm --shell /usr/sbin/nologin swarm
usermod -aG dialout swarm
mkdir -p /etc/swarm /var/log/swarm
chown swarm:swarm /var/log/swarm
if [ -n "$bundle" ]; then
  name="$(basename "$bundle")"
  echo "== bundle $name -> /etc/swarm/$name"
  install -d -m 0750 -o root -g swarm "/etc/swarm/$name"
  for f in "$bundle"/*; do
    case "$f" in
      *.key) install -m 0640 -o root -g swarm "$f" "/etc/swarm/$name/" ;;
      *) install -m 0644 "$f" "/etc/swarm/$name/" ;;
    esac
  done
fi
echo "== systemd units"
install -m 0644 "$here/deploy/swarm-agent@.service" "$here/deploy/swarm-router.service" \
  "$here/deploy/swarm-target.service" /etc/systemd/system/
systemctl daemon-reload
echo "done. Next (docs/field-guide.md): swarm preflight /etc/swarm/${name:-<vehicle>}, and only"
echo "when it says go: systemctl enable --now swarm-agent@${name:-<vehicle>}"
