#!/usr/bin/env bash
# Installs a staged reckon release on the robot (run as root, inside the staged directory):
# binaries to /usr/local/bin, the configuration to /etc/reckon (root's: the service cannot
# rewrite it), the hardened unit to /etc/systemd/system, and the service user `reckon` (in the
# dialout and i2c groups where they exist). Keeps an existing /etc/reckon/robot.toml. Does not
# start anything: `systemctl enable --now reckond` does.
set -euo pipefail
cd "$(dirname "$0")"
if [ "$(id -u)" -ne 0 ]; then
  echo "install.sh: run as root (sudo ./install.sh)" >&2
  exit 1
fi
groups=()
for group in dialout i2c; do
  getent group "$group" > /dev/null && groups+=("$group")
done
if ! id reckon > /dev/null 2>&1; then
  useradd --system --user-group --no-create-home --shell /usr/sbin/nologin reckon
  echo "install.sh: created the service user reckon"
fi
if [ ${#groups[@]} -gt 0 ]; then
  usermod -a -G "$(IFS=,; echo "${groups[*]}")" reckon
fi
install -o root -g root -m 0755 bin/* /usr/local/bin/
install -d -o root -g root -m 0755 /etc/reckon
if [ -e /etc/reckon/robot.toml ]; then
  install -o root -g root -m 0644 config/robot.toml /etc/reckon/robot.toml.new
  echo "install.sh: kept /etc/reckon/robot.toml; the shipped one is robot.toml.new"
else
  install -o root -g root -m 0644 config/robot.toml /etc/reckon/robot.toml
fi
install -o root -g root -m 0644 systemd/reckond.service /etc/systemd/system/reckond.service
if command -v systemctl > /dev/null; then
  systemctl daemon-reload || true
fi
/usr/local/bin/reckond --check /etc/reckon/robot.toml
echo "install.sh: done. Start with: systemctl enable --now reckond"
