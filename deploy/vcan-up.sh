#!/bin/sh
# Bring up a virtual CAN interface for HIL tests (default vcan0): ./deploy/vcan-up.sh [NAME]
# Needs root and a kernel with CONFIG_CAN_VCAN; systemd-networkd users can install
# systemd/80-vcan.netdev and systemd/80-vcan.network instead.
set -eu
name="${1:-vcan0}"

if [ "$(id -u)" -ne 0 ]; then
    echo "vcan-up: run as root (sudo $0 $name)" >&2
    exit 1
fi
if ! ip link show "$name" >/dev/null 2>&1; then
    if ! modprobe vcan 2>/dev/null && [ ! -d /sys/module/vcan ]; then
        echo "vcan-up: this kernel has no vcan module (CONFIG_CAN_VCAN); use the serial" >&2
        echo "vcan-up: transport over the pty hub instead: python -m hil.canhub --ports 3" >&2
        echo "vcan-up:   --dir /tmp/fin-can (docs/operator.md, \"Development\"; docs/hil.md)" >&2
        exit 2
    fi
    ip link add dev "$name" type vcan
fi
ip link set up "$name"
ip -details link show "$name"
