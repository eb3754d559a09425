#!/usr/bin/env bash
# Checks for the Debian/Ubuntu packages GraspSplats needs and installs the missing ones when
# it can (root, or sudo without a password); otherwise fails naming them.
#   always:       libegl1 libegl-mesa0 libopengl0 libgl1  (MuJoCo's offscreen EGL rendering)
#                 libusb-1.0-0 libgomp1                   (open3d)
#   --browser:    chromium                                 (the browser tests)
set -euo pipefail

need=()
have_lib() { ldconfig -p 2>/dev/null | grep -q "$1"; }
have_lib 'libEGL\.so\.1 ' || need+=(libegl1)
have_lib 'libEGL_mesa\.so\.0 ' || need+=(libegl-mesa0)
have_lib 'libOpenGL\.so\.0 ' || need+=(libopengl0)
have_lib 'libGL\.so\.1 ' || need+=(libgl1)
have_lib 'libusb-1\.0\.so\.0 ' || need+=(libusb-1.0-0)  # open3d links it
have_lib 'libgomp\.so\.1 ' || need+=(libgomp1)  # open3d, torch
if [[ "${1:-}" == "--browser" ]]; then
  command -v chromium >/dev/null 2>&1 || need+=(chromium)
fi
(( ${#need[@]} == 0 )) && exit 0

echo "graspsplats: installing Debian packages: ${need[*]}" >&2
if [[ $(id -u) == 0 ]] && command -v apt-get >/dev/null 2>&1; then
  apt-get update -qq
  DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends "${need[@]}" >/dev/null
elif command -v sudo >/dev/null 2>&1 && sudo -n true 2>/dev/null && command -v apt-get >/dev/null 2>&1; then
  sudo apt-get update -qq
  sudo DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends "${need[@]}" >/dev/null
else
  echo "graspsplats: missing system packages: ${need[*]}" >&2
  echo "  install them first:  sudo apt-get install ${need[*]}" >&2
  exit 1
fi
