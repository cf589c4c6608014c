# shellcheck shell=bash
# Set up (once) and enter the FREE bench environment. Sourced by ./free.
#
#  * A sourced system ROS 2 Jazzy (ROS_DISTRO=jazzy and rclpy importable) is used as is:
#    a venv with --system-site-packages (.venv-system) gets only the non-ROS deps.
#  * Otherwise .venv gets the pinned ROS 2 Jazzy wheels from PyPI plus the same deps.
#  * ros2_ws (the colcon workspace; ros2_ws/src is a committed symlink to ../src, which
#    colcon follows) is (re)built whenever the packages in src/ changed.
# Re-running is fast: installs are keyed on a hash of the requirement files, the build
# on a hash of src/ (package sources, manifests, configs, launch files; not tests).

FREE_ROOT=${FREE_ROOT:-$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)}
export FREE_ROOT

_free_log() { printf '[free] %s\n' "$*" >&2; }

_free_pick_python() {
  local c v
  for c in ${FREE_PYTHON:-} python3.12 python3.11 python3; do
    command -v "$c" >/dev/null 2>&1 || continue
    v=$("$c" -c 'import sys; print("%d.%d" % sys.version_info[:2])' 2>/dev/null) || continue
    case $v in 3.11|3.12) echo "$c"; return 0;; esac
  done
  return 1
}

_free_hash() { cat "$@" 2>/dev/null | sha256sum | cut -c1-16; }

_free_setup_venv() {
  local mode=$1 venv=$2 py stamp want
  if [ "$mode" = system ]; then
    want=$(_free_hash "$FREE_ROOT/requirements-py.txt"; echo system)
  else
    want=$(_free_hash "$FREE_ROOT/requirements.txt" "$FREE_ROOT/requirements-py.txt")
  fi
  stamp="$venv/.free-stamp"
  if [ -x "$venv/bin/python" ] && [ "$(cat "$stamp" 2>/dev/null)" = "$want" ]; then
    return 0
  fi
  if [ ! -x "$venv/bin/python" ]; then
    if [ "$mode" = system ]; then py=python3; else py=$(_free_pick_python) || {
      _free_log "need Python 3.11 or 3.12 (python3.12/python3.11/python3 on PATH)"; return 1; }
    fi
    local flags=()
    [ "$mode" = system ] && flags+=(--system-site-packages)
    _free_log "creating $venv ($("$py" --version 2>&1), $mode ROS 2)"
    if ! "$py" -m venv "${flags[@]}" "$venv" 2>/dev/null; then
      rm -rf "$venv"
      if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null; then
        _free_log "python venv module missing: installing python3-venv with apt-get"
        apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq python3-venv >/dev/null \
          || { _free_log "apt-get install python3-venv failed"; return 1; }
        "$py" -m venv "${flags[@]}" "$venv" || return 1
      else
        _free_log "python venv module missing: run 'sudo apt-get install python3-venv' and retry"; return 1
      fi
    fi
  fi
  _free_log "installing pinned dependencies into $venv (one time)"
  "$venv/bin/python" -m pip install -q --upgrade pip >/dev/null 2>&1 || true
  if [ "$mode" = system ]; then
    "$venv/bin/python" -m pip install -q -r "$FREE_ROOT/requirements-py.txt" || return 1
  else
    "$venv/bin/python" -m pip install -q -r "$FREE_ROOT/requirements.txt" -r "$FREE_ROOT/requirements-py.txt" || return 1
  fi
  echo "$want" > "$stamp"
}

_free_build() {
  local ws="$FREE_ROOT/ros2_ws" want
  want=$(cd "$FREE_ROOT" && find src -type f \( -name '*.py' -o -name '*.xml' -o -name '*.cfg' -o -name '*.yaml' -o -path '*/resource/*' \) \
         -not -path '*/__pycache__/*' -not -path '*/test/*' | LC_ALL=C sort | xargs sha256sum | sha256sum | cut -c1-16)
  if [ -f "$ws/install/setup.bash" ] && [ "$(cat "$ws/install/.free-src-hash" 2>/dev/null)" = "$want" ]; then
    return 0
  fi
  _free_log "colcon build (ros2_ws)"
  # a clean build: colcon never removes a module that was moved or deleted in src/, and a
  # stale copy in install/ would hide a broken import (5 ament_python packages: ~15 s)
  rm -rf "$ws/build" "$ws/install"
  if ! (cd "$ws" && colcon build --event-handlers console_cohesion- status- summary- >"$ws/colcon-build.log" 2>&1); then
    cat "$ws/colcon-build.log" >&2
    _free_log "colcon build failed (log: ros2_ws/colcon-build.log)"; return 1
  fi
  echo "$want" > "$ws/install/.free-src-hash"
}

free_env() {
  local mode=wheels venv="$FREE_ROOT/.venv"
  # Serialise set-up/build between concurrent ./free invocations.
  exec 9>"$FREE_ROOT/.free.lock"
  flock 9 2>/dev/null || true
  if [ "${ROS_DISTRO:-}" = jazzy ] && python3 -c 'import rclpy' >/dev/null 2>&1; then
    mode=system; venv="$FREE_ROOT/.venv-system"
  fi
  _free_setup_venv "$mode" "$venv" || return 1
  # shellcheck disable=SC1091
  VIRTUAL_ENV_DISABLE_PROMPT=1 . "$venv/bin/activate"
  _free_build || return 1
  flock -u 9 2>/dev/null || true
  exec 9>&-
  set +u
  # shellcheck disable=SC1091
  . "$FREE_ROOT/ros2_ws/install/setup.bash"
  export FREE_ROS_MODE=$mode
  # Default: keep the bench graph on this host (REP-less but the Jazzy way).
  export ROS_AUTOMATIC_DISCOVERY_RANGE=${ROS_AUTOMATIC_DISCOVERY_RANGE:-LOCALHOST}
}
