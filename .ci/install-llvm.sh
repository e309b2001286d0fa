#!/usr/bin/env bash
# Install Debian's libllvm19 where we can (root + apt); Mitsuba's llvm variant needs it.
# Never fails the build: simgi falls back to scalar_rgb and says so.
set -u
if ls /usr/lib/*/libLLVM-19.so* /usr/lib/llvm-19/lib/libLLVM*.so* >/dev/null 2>&1; then
  echo "libLLVM-19 present"; exit 0
fi
if [ "$(id -u)" = "0" ] && command -v apt-get >/dev/null 2>&1; then
  echo "installing libllvm19 with apt-get"
  (apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq libllvm19) \
    || echo "warning: could not install libllvm19; simgi will fall back to scalar_rgb"
else
  echo "note: not root or no apt-get; install libllvm19 yourself for the fast llvm variant"
fi
exit 0
