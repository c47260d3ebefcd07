#!/usr/bin/env bash
# Install the system packages the tests need, on Debian 12 (bookworm), when run as root.
#
# SAPIEN 3 (ManiSkill3) renders on a CPU-only machine through Mesa's software Vulkan driver (lavapipe),
# and needs Mesa >= 25: bookworm ships 22.3.6, which SAPIEN rejects, so the driver comes from
# bookworm-backports. The backports source reuses the URIs and Signed-By of the machine's own Debian
# source, so no host is hard-coded here.
#
# FFmpeg's shared libraries (bookworm's ffmpeg 5.1: libavutil57, libavcodec59, ...) are what torchcodec
# decodes LeRobot's videos with: its wheel ships one libtorchcodec_coreN.so per FFmpeg major (4 to 8) and
# no FFmpeg, so without them `import torchcodec` fails and LeRobot logs a ~100-line traceback before
# falling back to pyav. (Encoding does not need them: LeRobot encodes with PyAV's bundled FFmpeg.)
#
# Idempotent: installs only what is missing. Not root or not Debian: prints what to install and exits 0
# (the tests then report the missing renderer themselves; video decoding falls back to pyav).
set -euo pipefail

have_mesa25() {
  local v
  v=$(dpkg-query -W -f='${Version}' mesa-vulkan-drivers 2>/dev/null || true)
  [ -n "$v" ] && dpkg --compare-versions "$v" ge 25 && dpkg-query -W libvulkan1 >/dev/null 2>&1
}

have_ffmpeg() {
  dpkg-query -W -f='${Status}' ffmpeg 2>/dev/null | grep -q "install ok installed"
}

if have_mesa25 && have_ffmpeg; then
  echo "system deps: mesa-vulkan-drivers $(dpkg-query -W -f='${Version}' mesa-vulkan-drivers)" \
    "and ffmpeg $(dpkg-query -W -f='${Version}' ffmpeg) already installed"
  exit 0
fi
if [ "$(id -u)" != "0" ] || [ ! -f /etc/debian_version ]; then
  echo "system deps: not root on Debian; install Mesa >= 25 'mesa-vulkan-drivers', 'libvulkan1' and" \
    "FFmpeg's shared libraries ('ffmpeg', 4.x to 8.x) yourself" >&2
  exit 0
fi

export DEBIAN_FRONTEND=noninteractive
updated=0
if ! have_mesa25; then
  src=/etc/apt/sources.list.d/debian.sources
  bp=/etc/apt/sources.list.d/lerobot-salt-backports.sources
  if [ ! -f "$bp" ]; then
    [ -f "$src" ] || { echo "system deps: $src not found; cannot derive a bookworm-backports source" >&2; exit 1; }
    # First stanza of the machine's Debian source: its URIs and Signed-By.
    uris=$(awk '/^URIs:/{print $2; exit}' "$src")
    key=$(awk '/^Signed-By:/{print $2; exit}' "$src")
    printf 'Types: deb\nURIs: %s\nSuites: bookworm-backports\nComponents: main\nSigned-By: %s\n' "$uris" "$key" > "$bp"
  fi
  apt-get update -qq && updated=1
  apt-get install -y -qq -t bookworm-backports mesa-vulkan-drivers libvulkan1 >/dev/null
  echo "system deps: installed mesa-vulkan-drivers $(dpkg-query -W -f='${Version}' mesa-vulkan-drivers)"
fi
if ! have_ffmpeg; then
  [ "$updated" = 1 ] || apt-get update -qq
  apt-get install -y -qq --no-install-recommends ffmpeg >/dev/null
  echo "system deps: installed ffmpeg $(dpkg-query -W -f='${Version}' ffmpeg)"
fi
