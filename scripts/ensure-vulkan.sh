#!/usr/bin/env bash
# Makes sure a Vulkan driver is installed: when none is and we run as root, installs Mesa's
# lavapipe (Debian package mesa-vulkan-drivers). Prints what it found or did.
set -euo pipefail
found=$(ls /usr/share/vulkan/icd.d/*.json /etc/vulkan/icd.d/*.json 2>/dev/null || true)
if [ -n "$found" ] && ldconfig -p | grep libvulkan.so.1 >/dev/null; then
  echo "ensure-vulkan: Vulkan driver present: $(echo $found)"
  exit 0
fi
if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null; then
  echo "ensure-vulkan: installing mesa-vulkan-drivers (lavapipe) and libvulkan1"
  apt-get update -qq
  DEBIAN_FRONTEND=noninteractive apt-get install -y -qq mesa-vulkan-drivers libvulkan1 >/dev/null
else
  echo "ensure-vulkan: no Vulkan driver and cannot install one (need root and apt-get); GPU paths will fall back or fail" >&2
fi
