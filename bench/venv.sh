# Sourced by bench scripts: a venv under target/ with the peers (Open3D, plyfile, laspy).
# Installs once (Open3D needs libusb-1.0-0 and libgomp1 from Debian); fast afterwards.
BENCH_VENV="$(pwd)/target/bench-venv"
BENCH_PY="$BENCH_VENV/bin/python"
if [ ! -f "$BENCH_VENV/.installed" ]; then
  if ! dpkg -s libusb-1.0-0 libgomp1 >/dev/null 2>&1; then
    (apt-get update -qq && apt-get install -y -qq libusb-1.0-0 libgomp1) >/dev/null
  fi
  python3 -m venv "$BENCH_VENV"
  "$BENCH_VENV/bin/pip" install --quiet --disable-pip-version-check open3d-cpu plyfile laspy lazrs numpy
  touch "$BENCH_VENV/.installed"
fi
export BENCH_PY
