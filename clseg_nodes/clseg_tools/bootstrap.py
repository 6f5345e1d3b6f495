"""Set-up that `./clseg` runs before every subcommand; standard library only (it runs before the
pinned packages exist).

1. Installs `requirements.lock` into the venv when the lock file changed since the last install,
   then repairs the CMake files of the ROS message wheels, which name the wheel build host's Python
   include paths (/opt/python/cp312-cp312/...), so that clseg_msgs can be generated against them.
2. Builds `ros2_ws` with colcon when the interface definitions or the package metadata changed.
   The Python packages are symlink-installed, so editing a .py file needs no rebuild.
3. Executes `python -m clseg_tools.cli <args>` with the ROS environment set.

Each step leaves a stamp (a SHA-256 of its inputs) so that a second run with nothing changed costs
milliseconds. A step that fails leaves no stamp and is retried on the next run.
"""
from __future__ import annotations

import hashlib
import os
import shutil
import subprocess
import sys
import sysconfig
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
VENV = Path(os.environ.get("CLSEG_VENV", ROOT / ".venv"))
WS = ROOT / "ros2_ws"
INSTALL = WS / "install"
LOCK = ROOT / "requirements.lock"
PY_VER = f"python{sys.version_info.major}.{sys.version_info.minor}"
WHEEL_HOST_PREFIX = "/opt/python/cp312-cp312"
# What the pinned packages take once installed (6.7 GB measured: PyPI's torch is the CUDA build, 4 GB of it
# nvidia-* and triton; open3d, the ROS wheels, onnxruntime, scipy, ...) plus pip's unpacked downloads and
# the pydensecrf2 build; pip itself only says "No space left on device" halfway through.
INSTALL_NEEDS_GB = 9.0


def log(msg: str) -> None:
    print(f"[clseg] {msg}", file=sys.stderr, flush=True)


def digest(paths: list[Path]) -> str:
    """SHA-256 over the names and contents of the given files and of every file below the given dirs."""
    h = hashlib.sha256()
    for base in paths:
        files = sorted(p for p in base.rglob("*") if p.is_file()) if base.is_dir() else [base]
        for f in files:
            if "__pycache__" in f.parts:
                continue
            h.update(str(f.relative_to(ROOT)).encode())
            h.update(f.read_bytes() if f.exists() else b"<missing>")
    return h.hexdigest()


def stamp_ok(stamp: Path, want: str) -> bool:
    return stamp.is_file() and stamp.read_text().strip() == want


def run(cmd: list[str], **kw) -> None:
    t0 = time.monotonic()
    res = subprocess.run(cmd, **kw)
    if res.returncode != 0:
        log(f"error: `{' '.join(map(str, cmd[:4]))} ...` failed with exit code {res.returncode}")
        sys.exit(res.returncode)
    log(f"  done in {time.monotonic() - t0:.0f} s")


def repair_cmake_paths() -> int:
    """Point the message wheels' CMake exports at this venv's Python and numpy include dirs."""
    py_include = sysconfig.get_paths()["include"]
    site = VENV / "lib" / PY_VER / "site-packages"
    numpy_include = site / "numpy" / "_core" / "include"
    replacements = [
        (f"{WHEEL_HOST_PREFIX}/lib/{PY_VER}/site-packages/numpy/_core/include", str(numpy_include)),
        (f"{WHEEL_HOST_PREFIX}/include/{PY_VER}", py_include),
    ]
    fixed = 0
    for f in (VENV / "share").rglob("*.cmake"):
        text = f.read_text(errors="surrogateescape")
        if WHEEL_HOST_PREFIX not in text:
            continue
        for old, new in replacements:
            text = text.replace(old, new)
        f.write_text(text, errors="surrogateescape")
        fixed += 1
    return fixed


def check_free_space(where: Path, need_gb: float) -> None:
    """Stop before pip starts when the disk cannot hold the install, naming what to free or where to go."""
    free_gb = shutil.disk_usage(where if where.exists() else where.parent).free / 1e9
    if free_gb < need_gb:
        log(f"error: {free_gb:.1f} GB free on the disk of {where}; installing the pinned packages needs about "
            f"{need_gb:.0f} GB. Free some space, or put the venv on another disk with CLSEG_VENV=/path/.venv")
        sys.exit(1)


def ensure_python_packages() -> None:
    stamp = VENV / ".clseg-lock.sha256"
    want = digest([LOCK])
    if stamp_ok(stamp, want):
        return
    check_free_space(VENV, INSTALL_NEEDS_GB)
    log(f"installing the pinned Python packages from {LOCK.name} into {VENV} (first run: a few minutes)")
    # --no-cache-dir: a cache would hold a second copy of every wheel (about 1.5 GB) for no gain here.
    run([sys.executable, "-m", "pip", "install", "--disable-pip-version-check", "--no-input", "-q",
         "--no-cache-dir", "-r", str(LOCK)])
    log(f"repaired the include paths in {repair_cmake_paths()} CMake files of the ROS wheels")
    stamp.write_text(want)


def ros_env(base: dict[str, str] | None = None) -> dict[str, str]:
    """Environment in which rclpy finds clseg_msgs and the clseg Python packages."""
    env = dict(os.environ if base is None else base)
    site = VENV / "lib" / PY_VER / "site-packages"

    def prepend(var: str, parts: list[Path | str]) -> None:
        old = [p for p in env.get(var, "").split(os.pathsep) if p]
        new = [str(p) for p in parts]
        env[var] = os.pathsep.join(new + [p for p in old if p not in new])

    prepend("AMENT_PREFIX_PATH", [INSTALL, VENV])
    prepend("PYTHONPATH", [WS / "build" / "clseg_nodes", INSTALL / "lib" / PY_VER / "site-packages"])
    prepend("LD_LIBRARY_PATH", [INSTALL / "lib", VENV / "lib", *sorted(site.glob("ros_*.libs"))])
    prepend("PATH", [VENV / "bin"])
    env["_ROS_WHEELS_BOOTSTRAP_COMPLETE"] = "1"  # the library path above is complete
    env.setdefault("HOME", str(ROOT))
    env.setdefault("PYTHONUNBUFFERED", "1")
    # Keep DDS discovery on this machine unless the user chose otherwise (a robot sets SUBNET).
    env.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    # Shared-memory segments big enough for whole frames (see params/fastdds*.xml).
    profile = "fastdds_localhost.xml" if env["ROS_AUTOMATIC_DISCOVERY_RANGE"] == "LOCALHOST" else "fastdds.xml"
    env.setdefault("FASTRTPS_DEFAULT_PROFILES_FILE", str(ROOT / "params" / profile))
    env["CLSEG_ROOT"] = str(ROOT)
    return env


def ensure_workspace() -> None:
    stamp = INSTALL / ".clseg-sources.sha256"
    nodes = ROOT / "clseg_nodes"
    inputs = [ROOT / "clseg_msgs", WS / "src" / "tf2_msgs", nodes / "setup.py", nodes / "setup.cfg", nodes / "package.xml", LOCK]
    want = digest(inputs) + " " + " ".join(sorted(p.name for p in nodes.iterdir() if (p / "__init__.py").is_file()))
    if stamp_ok(stamp, want):
        return
    log("building ros2_ws with colcon (clseg_msgs, tf2_msgs, clseg_nodes)")
    env = ros_env()
    env["CMAKE_PREFIX_PATH"] = str(VENV)
    run([str(VENV / "bin" / "colcon"), "--log-base", str(WS / "log"), "build", "--merge-install",
         "--symlink-install", "--build-base", str(WS / "build"), "--install-base", str(INSTALL),
         "--base-paths", str(WS / "src"), "--event-handlers", "console_cohesion-", "status-",
         "--cmake-args", f"-DPython3_EXECUTABLE={VENV / 'bin' / 'python'}", "-DBUILD_TESTING=OFF"],
        cwd=WS, env=env, stdout=sys.stderr)  # keep stdout clean: `eval "$(./clseg env)"` reads it
    stamp.write_text(want)


def main(argv: list[str]) -> None:
    t0 = time.monotonic()
    ensure_python_packages()
    ensure_workspace()
    if time.monotonic() - t0 > 1.0:
        log(f"set-up finished in {time.monotonic() - t0:.0f} s")
    python = str(VENV / "bin" / "python")
    os.execve(python, [python, "-m", "clseg_tools.cli", *argv], ros_env())


if __name__ == "__main__":
    main(sys.argv[1:])
