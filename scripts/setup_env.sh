#!/usr/bin/env bash
# Set up everything codesign_ros needs on a fresh Debian machine, and nothing twice:
#   1. Debian packages (EvoGym's build needs cmake, a C++ compiler and the GL/X headers)
#   2. a project virtual environment (.venv) with the pinned wheels of requirements.txt
#   3. EvoGym 2.0.0 built from PyPI's sdist with pybind11 2.13.6 headers and numpy 2,
#      cached as a wheel for this user (built once per recipe, shared by every clone)
#   4. codesign_ros itself, installed in editable mode
# A stamp in .venv records what was installed; a second run with the same inputs does nothing.
set -euo pipefail

ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$ROOT"
PYTHON="${PYTHON:-python3.11}"
VENV="${CODESIGN_ROS_VENV:-$ROOT/.venv}"   # another folder: a second environment
# opt-in compiler flags for EvoGym's build, e.g. "-O3 -march=native" (bench/bench_sim_build.py
# measures what they give). Off by default: other flags may round otherwise, and then runs on
# unlike machines stop being bit-identical.
EVOGYM_CXXFLAGS="${CODESIGN_ROS_EVOGYM_CXXFLAGS:-}"
# the EvoGym wheel cache, like pip's own: per user, shared by every clone on this machine
CACHE="${CODESIGN_ROS_CACHE:-${XDG_CACHE_HOME:-$HOME/.cache}/codesign_ros}"
EVOGYM_VERSION=2.0.0
PYBIND11_VERSION=2.13.6

log() { printf '[setup] %s\n' "$*"; }

# --- 1. Debian packages -------------------------------------------------------------------
APT_PACKAGES=(cmake g++ make libgl-dev libglu1-mesa-dev libxrandr-dev libxinerama-dev
              libxcursor-dev libxi-dev iproute2)
missing=()
for p in "${APT_PACKAGES[@]}"; do
  dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q 'install ok installed' || missing+=("$p")
done
if ((${#missing[@]})); then
  log "installing Debian packages: ${missing[*]}"
  SUDO=""; [ "$(id -u)" -eq 0 ] || SUDO="sudo"
  $SUDO apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq --no-install-recommends "${missing[@]}"
fi

# --- 2. virtual environment ---------------------------------------------------------------
stamp_inputs() { cat requirements.txt scripts/setup_env.sh setup.py; echo "$EVOGYM_CXXFLAGS"; }
want="$(stamp_inputs | sha256sum | cut -d' ' -f1)"
STAMP="$VENV/.codesign_ros-installed"
if [ -f "$STAMP" ] && [ "$(cat "$STAMP")" = "$want" ] && [ -x "$VENV/bin/python" ]; then
  exit 0   # already set up with exactly these inputs
fi

if [ ! -x "$VENV/bin/python" ]; then
  log "creating $VENV with $($PYTHON --version)"
  "$PYTHON" -m venv "$VENV"
fi
# The wheels are installed by uv (pinned below, itself installed by pip): it installs them in
# parallel from its cache, 9 s where pip took over a minute. It gets pip's own configuration of
# this machine (indexes, find-links, constraints, certificate; see uv_args) and pip's resolution
# rule across indexes (the best match in any). Should uv not install, pip does it all
# (CODESIGN_ROS_INSTALLER=pip asks for that).
UV_VERSION=0.13.15
PIP=("$VENV/bin/python" -m pip --disable-pip-version-check -q)
# pip byte-compiles each wheel on one core; the wheels are compiled once at the end on all
# cores instead (compile_all below): torch alone took 22 s of pip, then 7 s and 9 s of
# compileall. Compiled they must be: with PYTHONDONTWRITEBYTECODE set, as on this machine, every
# process would compile every module it imports again.
compile_all() {
  # a few files in some wheels are not Python 3.11 (pip skips them too), hence no exit status
  "$VENV/bin/python" -m compileall -q -j 0 "$("$VENV/bin/python" -c \
      'import sysconfig; print(sysconfig.get_paths()["purelib"])')" > /dev/null || true
}
uv_args() {  # pip's configuration (files and PIP_* variables) as uv's arguments, one a line
  "$VENV/bin/python" -m pip config list 2>/dev/null | while IFS= read -r line; do
    key="${line%%=*}"; key="${key#*.}"; value="${line#*=}"; value="${value#\'}"
    value="${value%\'}"
    case "$key" in
      index-url|extra-index-url|find-links|constraint)
        for v in $value; do printf -- '--%s=%s\n' "$key" "$v"; done ;;
    esac
  done | awk '!seen[$0]++'  # a setting given by a file and a variable, once
}
INSTALLER=pip   # CODESIGN_ROS_INSTALLER=pip: pip alone
if [ "${CODESIGN_ROS_INSTALLER:-uv}" = uv ] \
   && "${PIP[@]}" install --no-compile "uv==$UV_VERSION" > /dev/null 2>&1; then
  INSTALLER=uv
  mapfile -t UV_ARGS < <(uv_args)
  cert="$("$VENV/bin/python" -m pip config get global.cert 2>/dev/null || true)"
  [ -z "${PIP_CERT:-$cert}" ] || export SSL_CERT_FILE="${PIP_CERT:-$cert}"
fi
install() {  # install [--no-deps] [--force-reinstall] [-e] what... into the environment
  if [ "$INSTALLER" = uv ]; then
    "$VENV/bin/uv" pip install -q --python "$VENV/bin/python" --index-strategy unsafe-best-match \
        "${UV_ARGS[@]}" "$@" && return
    log "uv could not install $*; pip does it"
  fi
  "${PIP[@]}" install --no-compile "$@"
}
# torch first, alone: the CPU build of 2.13.0 lies on this machine's disk; asking for it by
# exact version keeps the installer from resolving a multi-GB CUDA build.
install "torch==2.13.0"
install -r requirements.txt
# Rerun's Viewer sends usage analytics unless this user opted out; rerun-sdk 0.41 reads no
# environment variable that turns them off, only this per-user setting
# ($XDG_CONFIG_HOME/rerun/analytics.json). codesign_ros.viz sets it again before it logs.
"$VENV/bin/rerun" analytics disable

# --- 3. EvoGym, patched and cached --------------------------------------------------------
pytag="$("$VENV/bin/python" -c 'import sys; print(f"cp{sys.version_info.major}{sys.version_info.minor}")')"
# the wheels of one build recipe (this section of the script, to the build's end) live in a
# folder of their own
recipe="$( (sed -n '/^# --- 3\. EvoGym/,/^fi$/p' "$ROOT/scripts/setup_env.sh"
            [ -z "$EVOGYM_CXXFLAGS" ] || echo "CXXFLAGS=$EVOGYM_CXXFLAGS") | sha256sum | cut -c1-16)"
WHEELS="$CACHE/evogym-$recipe"
wheel="$(ls "$WHEELS"/evogym-"$EVOGYM_VERSION"-"$pytag"-*.whl 2>/dev/null | head -n1 || true)"
if [ -z "$wheel" ]; then
  log "building EvoGym $EVOGYM_VERSION for $pytag (once; cached in $WHEELS)"
  src="$(mktemp -d)"; built="$src/wheels"
  "${PIP[@]}" download --no-deps --no-binary :all: --ignore-requires-python \
      "evogym==$EVOGYM_VERSION" "pybind11==$PYBIND11_VERSION" -d "$src"
  tar -xzf "$src/evogym-$EVOGYM_VERSION.tar.gz" -C "$src"
  tar -xzf "$src/pybind11-$PYBIND11_VERSION.tar.gz" -C "$src"
  ev="$src/evogym-$EVOGYM_VERSION"
  # pybind11 2.9 (bundled) does not compile against CPython 3.11+; swap in 2.13.6's headers.
  rm -rf "$ev/evogym/simulator/externals/pybind11/include/pybind11"
  cp -r "$src/pybind11-$PYBIND11_VERSION/pybind11/include/pybind11" \
        "$ev/evogym/simulator/externals/pybind11/include/pybind11"
  # The sdist pins Python < 3.11 and numpy < 2; the code runs on both (verified on all tasks).
  sed -i -e 's/requires-python = ">=3.7, <3.11"/requires-python = ">=3.7"/' \
         -e 's/"numpy<2.0.0"/"numpy"/' "$ev/pyproject.toml"
  grep -q '"numpy<2' "$ev/pyproject.toml" && { echo "evogym pyproject patch failed" >&2; exit 1; }
  # Build with the system cmake (3.25): the cmake 4 wheel rejects the sdist's old minimum.
  flags=(); [ -z "$EVOGYM_CXXFLAGS" ] || flags=(env CXXFLAGS="$EVOGYM_CXXFLAGS")
  PATH="/usr/bin:$PATH" "${flags[@]}" "${PIP[@]}" wheel --no-deps --no-build-isolation "$ev" \
      -w "$built"
  mkdir -p "$WHEELS"
  for w in "$built"/*.whl; do  # into place whole: a clone set up at the same time sees it or not
    name="$(basename "$w")"
    cp "$w" "$WHEELS/.$name.tmp" && mv "$WHEELS/.$name.tmp" "$WHEELS/$name"
  done
  wheel="$(ls "$WHEELS"/evogym-"$EVOGYM_VERSION"-"$pytag"-*.whl | head -n1)"
  rm -rf "$src"
fi
install --no-deps --force-reinstall "$wheel"   # this recipe's build, even if one is installed

# --- 4. codesign_ros ----------------------------------------------------------------------
install --no-deps --no-build-isolation -e .
compile_all
"$VENV/bin/python" -c "import evogym, torch, torch_geometric, rclpy, codesign_ros" \
  || { echo "set-up finished but an import fails" >&2; exit 1; }
echo "$want" > "$STAMP"
log "environment ready: $VENV"
