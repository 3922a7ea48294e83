"""Run a command inside a small QEMU VM whose kernel has SocketCAN vcan.

Many kernels (containers, CI runners, WSL, hardened cloud images) ship
without CAN, so ``ip link add dev vcan0 type vcan`` fails and the tests
marked ``vcan`` cannot run.  This module boots Debian's stock kernel in
QEMU (software emulation, ``-accel tcg``), shares the host's whole root
filesystem with the guest over virtio-9p, ``switch_root``s into it,
creates ``vcan0`` and runs the command in the same working directory with
the same interpreter, venv and relevant environment variables.  The
command's stdout/stderr are written to files on the host and streamed back
live; its exit status becomes ours.

Entry points:

* ``trike vcan-vm [--timeout S] [--setup-only] -- CMD ...``
  (``python -m tools.bench.vcan_vm -- CMD ...`` works too)
* :func:`vcan_available` -- can this kernel do vcan right now?
* :func:`ensure_vm_assets` -- fetch/build/cache kernel, modules, initramfs
* :func:`run_in_vm` -- run one command in one VM boot, return its status

Assets are cached in ``~/.cache/trike-vcan-vm/`` (``$TRIKE_VCAN_VM_CACHE``
or ``$XDG_CACHE_HOME/trike-vcan-vm`` if set).  Host packages needed:
``qemu-system-x86`` and ``busybox-static`` (plus ``can-utils`` for the
candump/cansend tests); as root they are installed with ``apt-get``.
The kernel comes from Debian's ``linux-image-amd64`` via ``apt-get
download`` + ``dpkg -x`` (nothing is installed).  The initramfs archive
and the module dependency order are built in Python, so ``cpio`` and
``kmod`` are not needed.
"""

from __future__ import annotations

import argparse
import contextlib
import fcntl
import gzip
import io
import json
import lzma
import os
import re
import shlex
import shutil
import socket
import stat
import struct
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable, Iterable, Sequence
from pathlib import Path
from typing import BinaryIO

__all__ = [
    "VcanVMError",
    "vcan_available",
    "vm_possible",
    "ensure_vm_assets",
    "run_in_vm",
    "add_arguments",
    "run",
    "main",
]

# Bump when the init script or archive layout changes: cached initramfs
# images with another format number are rebuilt (the kernel is kept).
INITRAMFS_FORMAT = 5

#: Exit status for "the VM itself failed" (did not boot, crashed, no status).
EXIT_VM_ERROR = 125
#: Exit status for "the command did not finish within --timeout".
EXIT_TIMEOUT = 124

DEFAULT_TIMEOUT = 600.0
#: Kernel boot up to the "stage1" marker; ~3 s here, generous for slow CI.
BOOT_TIMEOUT = 180.0

MARKER = "trike-vcan-vm:"

#: Modules for mounting the host root over virtio-9p, in load order.
#: Some may be built into a given kernel or absent: those are skipped.
BOOT_MODULES = (
    "virtio_ring", "virtio", "virtio_pci_legacy_dev", "virtio_pci_modern_dev",
    "virtio_pci", "9pnet", "9pnet_virtio", "netfs", "fscache", "9p",
)
#: SocketCAN modules, in load order.
CAN_MODULES = ("can", "can_raw", "can_dev", "vcan")
#: Nice to have (python-can's send_periodic uses BCM; ISO-TP, gateway, J1939).
OPTIONAL_MODULES = ("can_bcm", "can_gw", "can_isotp", "can_j1939")
#: Without these (as module or built-in) the VM cannot work at all.
REQUIRED_MODULES = ("virtio_pci", "9pnet_virtio", "9p", "can", "can_raw", "vcan")

#: Host tool -> Debian package providing it.
REQUIRED_PACKAGES = {"qemu-system-x86_64": "qemu-system-x86", "busybox": "busybox-static"}
#: Used by tests (candump/cansend/canplayer), installed when we can.
TEST_PACKAGES = {"candump": "can-utils"}
KERNEL_METAPACKAGE = "linux-image-amd64"

#: Host environment variables passed through to the command in the VM
#: (plus every TRIKE_* variable).
PASS_ENV = (
    "PATH", "HOME", "USER", "LOGNAME", "VIRTUAL_ENV", "PYTHONPATH", "CI",
    "REQUIRE_VCAN", "LANG", "LC_ALL", "LC_CTYPE", "TZ", "PYTHONHASHSEED",
)

#: busybox applets the stage-1 init uses (symlinked in the initramfs).
_APPLETS = ("sh", "mount", "insmod", "switch_root", "mkdir", "cat", "sed",
            "sleep", "poweroff", "dmesg", "ls", "tail")

Progress = Callable[[str], object]


class VcanVMError(RuntimeError):
    """The VM could not be set up, did not boot, or timed out."""

    def __init__(self, message: str, exit_code: int = EXIT_VM_ERROR):
        super().__init__(message)
        self.exit_code = exit_code


# --------------------------------------------------------------------------
# Is vcan available on this kernel?
# --------------------------------------------------------------------------

ARPHRD_CAN = 280


def _iface_state(iface: str) -> tuple[bool, bool]:
    """(exists as a CAN interface, is administratively up)."""
    base = Path("/sys/class/net", iface)
    try:
        if int((base / "type").read_text().strip()) != ARPHRD_CAN:
            return False, False
        flags = int((base / "flags").read_text().strip(), 16)
    except (OSError, ValueError):
        return False, False
    return True, bool(flags & 0x1)


def _ip(*args: str) -> bool:
    ip = shutil.which("ip") or next((p for p in ("/usr/sbin/ip", "/sbin/ip", "/bin/ip")
                                     if os.path.exists(p)), None)
    if ip is None:
        return False
    try:
        return subprocess.run([ip, *args], stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                              stderr=subprocess.DEVNULL, timeout=20).returncode == 0
    except (OSError, subprocess.TimeoutExpired):
        return False


def vcan_available(iface: str = "vcan0", create: bool = True) -> bool:
    """True if ``iface`` is a CAN interface that is up and a raw CAN socket can bind it.

    If it does not exist (or is down) and ``create`` is true, try
    ``ip link add dev IFACE type vcan`` / ``ip link set up IFACE`` first
    (works as root on a kernel with the vcan module).
    """
    if not hasattr(socket, "AF_CAN") or not hasattr(socket, "CAN_RAW"):
        return False
    exists, up = _iface_state(iface)
    if not exists and create:
        _ip("link", "add", "dev", iface, "type", "vcan")
        exists, up = _iface_state(iface)
    if exists and not up and create:
        _ip("link", "set", "up", iface)
        exists, up = _iface_state(iface)
    if not (exists and up):
        return False
    try:
        with socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW) as s:
            s.bind((iface,))
    except OSError:
        return False
    return True


# --------------------------------------------------------------------------
# Host packages
# --------------------------------------------------------------------------

def cache_dir() -> Path:
    if os.environ.get("TRIKE_VCAN_VM_CACHE"):
        return Path(os.environ["TRIKE_VCAN_VM_CACHE"]).expanduser()
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "trike-vcan-vm"


def _is_root() -> bool:
    return os.geteuid() == 0


def _elf_is_static(path: Path) -> bool:
    """True if ``path`` is an ELF executable without a PT_INTERP (dynamic loader)."""
    try:
        with open(path, "rb") as f:
            hdr = f.read(64)
            if hdr[:4] != b"\x7fELF" or hdr[4] != 2:  # 64-bit only
                return False
            end = "<" if hdr[5] == 1 else ">"
            phoff, = struct.unpack_from(end + "Q", hdr, 0x20)
            phentsize, phnum = struct.unpack_from(end + "HH", hdr, 0x36)
            f.seek(phoff)
            ph = f.read(phentsize * phnum)
    except OSError:
        return False
    for i in range(phnum):
        p_type, = struct.unpack_from(end + "I", ph, i * phentsize)
        if p_type == 3:  # PT_INTERP
            return False
    return True


def _find_static_busybox() -> Path | None:
    cands = [shutil.which("busybox"), "/bin/busybox", "/usr/bin/busybox"]
    for c in cands:
        if c and Path(c).is_file() and _elf_is_static(Path(c)):
            return Path(c).resolve()
    return None


def _find_qemu() -> str | None:
    return shutil.which("qemu-system-x86_64")


def _missing(pkgs: dict[str, str]) -> list[str]:
    out = []
    for tool, pkg in pkgs.items():
        found = _find_static_busybox() if tool == "busybox" else shutil.which(tool)
        if not found:
            out.append(pkg)
    return out


def _run_quiet(cmd: Sequence[str], cwd: Path | None = None, timeout: float = 1800) -> subprocess.CompletedProcess:
    env = dict(os.environ, DEBIAN_FRONTEND="noninteractive")
    return subprocess.run(list(cmd), cwd=cwd, env=env, stdin=subprocess.DEVNULL,
                          stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                          timeout=timeout)


_apt_updated = False


def _apt(cmd: Sequence[str], progress: Progress, cwd: Path | None = None) -> subprocess.CompletedProcess:
    """Run an apt command; if it fails, ``apt-get update`` once and retry."""
    global _apt_updated
    r = _run_quiet(cmd, cwd=cwd)
    if r.returncode != 0 and not _apt_updated and _is_root():
        progress("vcan-vm: apt-get update")
        _run_quiet(["apt-get", "update", "-q"])
        _apt_updated = True
        r = _run_quiet(cmd, cwd=cwd)
    return r


def ensure_packages(pkgs: Iterable[str], progress: Progress = print) -> None:
    """``apt-get install -y`` the given Debian packages (root only)."""
    pkgs = list(dict.fromkeys(pkgs))
    if not pkgs:
        return
    if not (_is_root() and shutil.which("apt-get")):
        raise VcanVMError(
            "trike vcan-vm needs these Debian/Ubuntu packages: " + " ".join(pkgs)
            + "\n  install them with:  sudo apt-get install -y " + " ".join(pkgs))
    progress(f"vcan-vm: apt-get install -y {' '.join(pkgs)}")
    r = _apt(["apt-get", "install", "-y", "-q", "--no-install-recommends",
              "-o", "DPkg::Lock::Timeout=300", *pkgs], progress)
    if r.returncode != 0:
        raise VcanVMError(f"apt-get install {' '.join(pkgs)} failed:\n{r.stdout[-3000:]}")


def ensure_can_utils(progress: Progress = print) -> bool:
    """Make candump/cansend available if possible; True if they are."""
    missing = _missing(TEST_PACKAGES)
    if missing and _is_root() and shutil.which("apt-get"):
        try:
            ensure_packages(missing, progress)
        except VcanVMError as e:
            progress(f"vcan-vm: warning: {e}")
    return not _missing(TEST_PACKAGES)


# --------------------------------------------------------------------------
# Kernel modules: ELF .modinfo parsing, dependency order
# --------------------------------------------------------------------------

def _norm(name: str) -> str:
    return name.replace("-", "_")


def _module_stem(filename: str) -> str:
    for suf in (".ko.xz", ".ko.zst", ".ko.gz", ".ko"):
        if filename.endswith(suf):
            return filename[: -len(suf)]
    return filename


def _read_module(path: Path) -> bytes:
    """Module bytes, decompressed (.ko.xz/.ko.gz natively, .ko.zst via the zstd tool)."""
    n = path.name
    if n.endswith(".ko.xz"):
        return lzma.decompress(path.read_bytes())
    if n.endswith(".ko.gz"):
        return gzip.decompress(path.read_bytes())
    if n.endswith(".ko.zst"):
        z = shutil.which("zstd")
        if not z:
            raise VcanVMError(f"{n} is zstd-compressed: install the 'zstd' package")
        return subprocess.run([z, "-dc", str(path)], check=True, stdout=subprocess.PIPE).stdout
    return path.read_bytes()


def modinfo(data: bytes) -> dict[str, str]:
    """The ``.modinfo`` section of a kernel module (key=value strings)."""
    if data[:4] != b"\x7fELF" or data[4] != 2:
        raise ValueError("not a 64-bit ELF kernel module")
    end = "<" if data[5] == 1 else ">"
    shoff, = struct.unpack_from(end + "Q", data, 0x28)
    shentsize, shnum, shstrndx = struct.unpack_from(end + "HHH", data, 0x3A)

    def sh(i: int) -> tuple[int, int, int]:
        base = shoff + i * shentsize
        name, = struct.unpack_from(end + "I", data, base)
        off, size = struct.unpack_from(end + "QQ", data, base + 0x18)
        return name, off, size

    _, stroff, strsize = sh(shstrndx)
    strtab = data[stroff:stroff + strsize]
    info: dict[str, str] = {}
    for i in range(shnum):
        name, off, size = sh(i)
        if strtab[name:strtab.index(b"\0", name)] == b".modinfo":
            for entry in data[off:off + size].split(b"\0"):
                if b"=" in entry:
                    k, v = entry.decode("utf-8", "replace").split("=", 1)
                    info.setdefault(k, v)
            break
    return info


def load_order(wanted: Sequence[str], deps: dict[str, list[str]], available: set[str]) -> list[str]:
    """Modules to insmod, dependencies first, keeping ``wanted``'s order otherwise.

    ``deps`` maps a module to the modules it needs; names not in
    ``available`` (built-in or missing) are skipped.
    """
    order: list[str] = []
    visiting: set[str] = set()

    def visit(m: str) -> None:
        m = _norm(m)
        if m in order or m not in available or m in visiting:
            return
        visiting.add(m)
        for d in deps.get(m, []):
            visit(d)
        visiting.discard(m)
        order.append(m)

    for m in wanted:
        visit(m)
    return order


# --------------------------------------------------------------------------
# initramfs: newc cpio written in Python
# --------------------------------------------------------------------------

class _Cpio:
    """Minimal writer for the ``newc`` cpio format the kernel unpacks."""

    def __init__(self) -> None:
        self.buf = io.BytesIO()
        self.ino = 1

    def _entry(self, name: str, mode: int, data: bytes = b"", rdev: tuple[int, int] = (0, 0)) -> None:
        nb = name.encode() + b"\0"
        fields = (self.ino, mode, 0, 0, 1, 0, len(data), 0, 0, rdev[0], rdev[1], len(nb), 0)
        self.ino += 1
        self.buf.write(b"070701" + b"".join(b"%08X" % f for f in fields))
        self.buf.write(nb)
        self.buf.write(b"\0" * (-(110 + len(nb)) % 4))
        self.buf.write(data)
        self.buf.write(b"\0" * (-len(data) % 4))

    def dir(self, name: str) -> None:
        self._entry(name, stat.S_IFDIR | 0o755)

    def file(self, name: str, data: bytes, mode: int = 0o644) -> None:
        self._entry(name, stat.S_IFREG | mode, data)

    def symlink(self, name: str, target: str) -> None:
        self._entry(name, stat.S_IFLNK | 0o777, target.encode())

    def chardev(self, name: str, major: int, minor: int) -> None:
        self._entry(name, stat.S_IFCHR | 0o600, rdev=(major, minor))

    def finish(self) -> bytes:
        self._entry("TRAILER!!!", 0)
        data = self.buf.getvalue()
        return data + b"\0" * (-len(data) % 512)


def read_cpio(data: bytes) -> dict[str, tuple[int, bytes]]:
    """Parse a newc archive into {name: (mode, data)} (for tests)."""
    out: dict[str, tuple[int, bytes]] = {}
    pos = 0
    while True:
        if data[pos:pos + 6] != b"070701":
            raise ValueError(f"bad cpio magic at {pos}")
        f = [int(data[pos + 6 + 8 * i: pos + 14 + 8 * i], 16) for i in range(13)]
        mode, size, namesize = f[1], f[6], f[11]
        pos += 110
        name = data[pos:pos + namesize - 1].decode()
        pos += namesize + (-(110 + namesize) % 4)
        body = data[pos:pos + size]
        pos += size + (-size % 4)
        if name == "TRAILER!!!":
            return out
        out[name] = (mode, body)


def build_init_script(modules: Sequence[str]) -> str:
    """Stage-1 /init (busybox sh): load modules, mount host / over 9p, switch_root.

    The job directory (on the host filesystem) comes from the kernel
    command line ``trike_job=DIR``; stage 2 is ``DIR/stage2.sh`` run by the
    host's /bin/sh as PID 1.
    """
    mods = " ".join(modules)
    return f"""#!/bin/sh
# trike vcan-vm stage 1 (initramfs, busybox)
PATH=/bin
mount -t proc proc /proc
mount -t sysfs sysfs /sys
mount -t devtmpfs devtmpfs /dev
echo "{MARKER} stage1"
fail() {{ echo "{MARKER} FAILED: $*"; echo o > /proc/sysrq-trigger; sleep 30; }}
for m in {mods}; do
    if [ -e /modules/$m.ko ]; then
        insmod /modules/$m.ko || echo "{MARKER} warning: insmod $m failed"
    fi
done
job=$(sed -n 's/.*trike_job=\\([^ ]*\\).*/\\1/p' /proc/cmdline)
[ -n "$job" ] || fail "no trike_job= on the kernel command line"
# The host root, read-mostly: page-cached (cache=loose is ~2-3x faster for
# Python imports than uncached 9p); written data is flushed by stage 2's sync.
opts=$(sed -n 's/.*trike_9p=\\([^ ]*\\).*/\\1/p' /proc/cmdline)
mount -t 9p -o trans=virtio,version=9p2000.L,msize=512000,${{opts:-cache=loose}} hostroot /mnt \\
    || fail "cannot mount the host root over virtio-9p"
# The job directory (command output, exit status), uncached so the host sees it live.
mount -t 9p -o trans=virtio,version=9p2000.L,msize=512000 trikejob "/mnt$job" \\
    || fail "cannot mount the job directory $job over virtio-9p"
[ -f "/mnt$job/stage2.sh" ] || fail "$job/stage2.sh not found on the host"
mount --move /proc /mnt/proc || fail "mount --move /proc"
mount --move /sys /mnt/sys || fail "mount --move /sys"
mount --move /dev /mnt/dev || fail "mount --move /dev"
exec switch_root /mnt /bin/sh "$job/stage2.sh"
fail "switch_root failed"
"""


def build_stage2_script(argv: Sequence[str], cwd: Path, env: dict[str, str], job: Path) -> str:
    """Stage 2, run as PID 1 by the host's /bin/sh inside the VM.

    Sets up vcan0, runs ``argv`` in ``cwd`` with exactly ``env``, stdout and
    stderr to files in ``job``, writes the exit status to ``job/status``
    and powers off.
    """
    q = shlex.quote
    j = q(str(job))
    envs = " ".join(q(f"{k}={v}") for k, v in sorted(env.items()))
    cmd = " ".join(q(a) for a in argv)
    return f"""#!/bin/sh
# trike vcan-vm stage 2 (host root filesystem, PID 1)
PATH=/usr/local/sbin:/usr/local/bin:/usr/sbin:/usr/bin:/sbin:/bin
export PATH
J={j}
mkdir -p /dev/shm /dev/pts
mount -t tmpfs -o mode=1777 tmpfs /dev/shm
mount -t devpts devpts /dev/pts 2>/dev/null
mount -t tmpfs -o mode=1777 tmpfs "$J/tmp"
ip link set lo up
if ip link add dev vcan0 type vcan && ip link set up vcan0; then
    echo "{MARKER} ready: vcan0 up"
else
    echo "{MARKER} warning: could not create vcan0" | tee -a "$J/stderr"
fi
( cd {q(str(cwd))} && exec env -i {envs} {cmd} ) >>"$J/stdout" 2>>"$J/stderr" </dev/null
rc=$?
echo "$rc" > "$J/status.tmp" && mv "$J/status.tmp" "$J/status"
echo "{MARKER} done rc=$rc"
sync
echo o > /proc/sysrq-trigger
sleep 60
"""


def vm_environment(extra: dict[str, str] | None = None, job: Path | None = None) -> dict[str, str]:
    """The environment the command sees inside the VM."""
    env = {k: v for k, v in os.environ.items() if k in PASS_ENV or k.startswith("TRIKE_")}
    env.setdefault("PATH", "/usr/local/bin:/usr/bin:/bin:/usr/local/sbin:/usr/sbin:/sbin")
    # Run as if our venv were activated, so `trike vcan-vm -- trike ...` or `-- pytest` work
    # when trike itself was started as .venv/bin/trike.
    if sys.prefix != sys.base_prefix:
        venv_bin = str(Path(sys.prefix) / "bin")
        if venv_bin not in env["PATH"].split(":"):
            env["PATH"] = venv_bin + ":" + env["PATH"]
        env.setdefault("VIRTUAL_ENV", sys.prefix)
    # the guest's ip/candump live in sbin on some systems
    for p in ("/usr/sbin", "/sbin"):
        if p not in env["PATH"].split(":"):
            env["PATH"] += ":" + p
    env.update(TRIKE_IN_VCAN_VM="1", PYTHONDONTWRITEBYTECODE="1", PYTHONUNBUFFERED="1")
    if job is not None:
        env["TMPDIR"] = str(job / "tmp")
    env.update(extra or {})
    return env


# --------------------------------------------------------------------------
# Asset cache
# --------------------------------------------------------------------------

@contextlib.contextmanager
def _locked(path: Path):
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "a+") as f:
        fcntl.flock(f, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(f, fcntl.LOCK_UN)


def _manifest(assets: Path) -> dict:
    try:
        return json.loads((assets / "manifest.json").read_text())
    except (OSError, ValueError):
        return {}


def _current_assets(root: Path) -> Path | None:
    try:
        name = (root / "current").read_text().strip()
    except OSError:
        return None
    d = root / name
    m = _manifest(d)
    if m and (d / "vmlinuz").is_file() and (d / "modules").is_dir():
        return d
    return None


def _resolve_kernel_package(progress: Progress) -> str:
    r = _apt(["apt-cache", "depends", KERNEL_METAPACKAGE], progress)
    for line in r.stdout.splitlines():
        line = line.strip()
        if line.startswith("Depends:") and line.split()[1].startswith("linux-image-"):
            return line.split()[1]
    raise VcanVMError(f"cannot resolve {KERNEL_METAPACKAGE} with apt-cache:\n{r.stdout[-2000:]}")


def _fetch_kernel(root: Path, progress: Progress) -> Path:
    if not (shutil.which("apt-get") and shutil.which("dpkg")):
        raise VcanVMError("fetching the VM kernel needs apt-get and dpkg (a Debian/Ubuntu host)")
    pkg = _resolve_kernel_package(progress)
    assets = root / pkg
    work = Path(tempfile.mkdtemp(prefix="fetch-", dir=root))
    try:
        progress(f"vcan-vm: apt-get download {pkg}")
        os.chmod(work, 0o777)  # lets apt's sandbox user write the .deb
        r = _apt(["apt-get", "download", pkg], progress, cwd=work)
        debs = list(work.glob("*.deb"))
        if r.returncode != 0 or not debs:
            raise VcanVMError(f"apt-get download {pkg} failed:\n{r.stdout[-3000:]}")
        progress(f"vcan-vm: unpacking {debs[0].name}")
        tree = work / "root"
        r = _run_quiet(["dpkg", "-x", str(debs[0]), str(tree)])
        if r.returncode != 0:
            raise VcanVMError(f"dpkg -x failed:\n{r.stdout[-2000:]}")
        kernels = sorted((tree / "boot").glob("vmlinuz-*"))
        moddirs = sorted(p for base in ("lib/modules", "usr/lib/modules")
                         for p in (tree / base).glob("*") if p.is_dir())
        if not kernels or not moddirs:
            raise VcanVMError(f"{debs[0].name} has no /boot/vmlinuz-* or /lib/modules/*")
        kver = moddirs[0].name
        builtin = set()
        bf = moddirs[0] / "modules.builtin"
        if bf.exists():
            builtin = {_norm(_module_stem(Path(l).name)) for l in bf.read_text().split()}
        files = {_norm(_module_stem(p.name)): p for p in moddirs[0].rglob("*.ko*")}
        # dependency closure of everything we want, from each module's .modinfo
        deps: dict[str, list[str]] = {}
        todo = [_norm(m) for m in (*BOOT_MODULES, *CAN_MODULES, *OPTIONAL_MODULES)]
        blobs: dict[str, bytes] = {}
        while todo:
            m = todo.pop()
            if m in blobs or m not in files:
                continue
            blobs[m] = _read_module(files[m])
            deps[m] = [_norm(d) for d in modinfo(blobs[m]).get("depends", "").split(",") if d]
            todo.extend(deps[m])
        for m in REQUIRED_MODULES:
            if m not in blobs and m not in builtin:
                raise VcanVMError(f"kernel {kver} has no {m} module (neither loadable nor built in)")
        tmp_assets = Path(tempfile.mkdtemp(prefix="new-", dir=root))
        (tmp_assets / "modules").mkdir()
        shutil.copy2(kernels[-1], tmp_assets / "vmlinuz")
        for m, blob in blobs.items():
            (tmp_assets / "modules" / f"{m}.ko").write_bytes(blob)
        order = load_order([*BOOT_MODULES, *CAN_MODULES, *OPTIONAL_MODULES], deps, set(blobs))
        (tmp_assets / "manifest.json").write_text(json.dumps({
            "package": pkg, "deb": debs[0].name, "kernel_release": kver,
            "modules": order, "deps": deps, "builtin_wanted": sorted(
                _norm(m) for m in (*BOOT_MODULES, *CAN_MODULES, *OPTIONAL_MODULES)
                if _norm(m) in builtin),
        }, indent=1) + "\n")
        if assets.exists():
            shutil.rmtree(assets)
        tmp_assets.rename(assets)
        return assets
    finally:
        shutil.rmtree(work, ignore_errors=True)


def _elf_has_pvh_note(data: bytes) -> bool:
    """True if an ELF vmlinux has the Xen PVH entry note QEMU can boot directly."""
    if data[:4] != b"\x7fELF" or data[4] != 2 or data[5] != 1:
        return False
    phoff, = struct.unpack_from("<Q", data, 0x20)
    phentsize, phnum = struct.unpack_from("<HH", data, 0x36)
    for i in range(phnum):
        p_type, _, p_offset, _, _, p_filesz = struct.unpack_from("<IIQQQQ", data, phoff + i * phentsize)
        if p_type != 4:  # PT_NOTE
            continue
        pos, end = p_offset, p_offset + p_filesz
        while pos + 12 <= end:
            namesz, descsz, ntype = struct.unpack_from("<III", data, pos)
            name = data[pos + 12:pos + 12 + namesz]
            if name.rstrip(b"\0") == b"Xen" and ntype == 18:  # XEN_ELFNOTE_PHYS32_ENTRY
                return True
            pos += 12 + (namesz + 3) // 4 * 4 + (descsz + 3) // 4 * 4
    return False


def extract_vmlinux(bzimage: bytes) -> bytes | None:
    """The uncompressed ELF kernel inside a bzImage, if it is PVH-bootable.

    Booting that directly skips the kernel's self-decompression, which
    takes ~5 s under TCG emulation (boot: ~8.5 s -> ~3.5 s).
    """
    candidates = [(bzimage.find(b"\xfd7zXZ\x00"), "xz"), (bzimage.find(b"\x1f\x8b\x08"), "gz"),
                  (bzimage.find(b"\x28\xb5\x2f\xfd"), "zstd")]
    for off, kind in sorted(c for c in candidates if c[0] >= 0):
        try:
            if kind == "xz":
                data = lzma.LZMADecompressor(format=lzma.FORMAT_XZ).decompress(bzimage[off:])
            elif kind == "gz":
                import zlib
                data = zlib.decompressobj(16 + zlib.MAX_WBITS).decompress(bzimage[off:])
            else:
                z = shutil.which("zstd")
                if not z:
                    continue
                data = subprocess.run([z, "-dc"], input=bzimage[off:], stdout=subprocess.PIPE,
                                      stderr=subprocess.DEVNULL).stdout
        except (lzma.LZMAError, OSError, EOFError, ValueError):
            continue
        if _elf_has_pvh_note(data):
            return data
    return None


def _boot_image(assets: Path, progress: Progress) -> Path:
    """``vmlinux`` (fast PVH boot) if it can be had, else ``vmlinuz``."""
    m = _manifest(assets)
    if "boot_image" not in m:
        data = None
        if os.environ.get("TRIKE_VCAN_VM_BZIMAGE") != "1":
            progress("vcan-vm: extracting vmlinux from vmlinuz (faster boot)")
            data = extract_vmlinux((assets / "vmlinuz").read_bytes())
        if data is not None:
            (assets / "vmlinux.tmp").write_bytes(data)
            (assets / "vmlinux.tmp").rename(assets / "vmlinux")
        m["boot_image"] = "vmlinux" if data is not None else "vmlinuz"
        (assets / "manifest.json").write_text(json.dumps(m, indent=1) + "\n")
    img = assets / m["boot_image"]
    return img if img.is_file() else assets / "vmlinuz"


def _build_initramfs(assets: Path, busybox: Path) -> Path:
    m = _manifest(assets)
    order = m["modules"]
    c = _Cpio()
    for d in ("bin", "dev", "proc", "sys", "mnt", "modules"):
        c.dir(d)
    c.chardev("dev/console", 5, 1)
    c.chardev("dev/null", 1, 3)
    c.file("bin/busybox", busybox.read_bytes(), 0o755)
    for a in _APPLETS:
        c.symlink(f"bin/{a}", "busybox")
    for name in order:
        c.file(f"modules/{name}.ko", (assets / "modules" / f"{name}.ko").read_bytes())
    c.file("init", build_init_script(order).encode(), 0o755)
    out = assets / "initramfs.cpio.gz"
    tmp = out.with_suffix(".tmp")
    tmp.write_bytes(gzip.compress(c.finish(), 6))
    tmp.rename(out)
    m["initramfs_format"] = INITRAMFS_FORMAT
    m["busybox"] = str(busybox)
    (assets / "manifest.json").write_text(json.dumps(m, indent=1) + "\n")
    return out


def ensure_vm_assets(progress: Progress = print) -> Path:
    """Make sure QEMU, a static busybox, the kernel, its modules and the
    initramfs are there; return the asset directory (``vmlinuz``,
    ``initramfs.cpio.gz``, ``manifest.json``).

    Missing host packages are installed with ``apt-get install -y`` when
    running as root; otherwise :class:`VcanVMError` says what to install.
    The first call takes ~15-30 s, later ones only check the cache.
    """
    missing, optional = _missing(REQUIRED_PACKAGES), _missing(TEST_PACKAGES)
    if missing and optional and _is_root() and shutil.which("apt-get"):
        with contextlib.suppress(VcanVMError):  # one apt transaction for all, if it works
            ensure_packages(missing + optional, progress)
        missing, optional = _missing(REQUIRED_PACKAGES), _missing(TEST_PACKAGES)
    if missing:
        ensure_packages(missing, progress)  # as root: installs; else raises saying what to install
    if optional and not ensure_can_utils(progress):
        progress(f"vcan-vm: note: {' '.join(optional)} not installed (candump/cansend tests "
                 "will skip)")
    busybox = _find_static_busybox()
    if busybox is None:
        raise VcanVMError("no statically linked busybox found: install busybox-static")
    root = cache_dir()
    root.mkdir(parents=True, exist_ok=True)
    with _locked(root / ".lock"):
        assets = _current_assets(root)
        if assets is None:
            t0 = time.monotonic()
            assets = _fetch_kernel(root, progress)
            (root / "current").write_text(assets.name + "\n")
            progress(f"vcan-vm: kernel {_manifest(assets)['kernel_release']} cached in "
                     f"{assets} ({time.monotonic() - t0:.1f} s)")
        if (_manifest(assets).get("initramfs_format") != INITRAMFS_FORMAT
                or not (assets / "initramfs.cpio.gz").is_file()):
            progress("vcan-vm: building initramfs")
            _build_initramfs(assets, busybox)
        _boot_image(assets, progress)
        for stale in root.glob("fetch-*"):
            shutil.rmtree(stale, ignore_errors=True)
    return assets


def vm_possible() -> tuple[bool, str]:
    """Can :func:`run_in_vm` work here (now, or after installing packages as root)?"""
    if sys.platform != "linux" or os.uname().machine not in ("x86_64", "amd64"):
        return False, "trike vcan-vm needs an x86-64 Linux host"
    if os.environ.get("TRIKE_VCAN_VM", "").lower() in ("0", "no", "off", "never"):
        return False, "disabled by TRIKE_VCAN_VM=0"
    missing = _missing(REQUIRED_PACKAGES)
    if missing and not (_is_root() and shutil.which("apt-get")):
        return False, ("no vcan0 here and the vcan VM needs: "
                       f"sudo apt-get install -y {' '.join(missing)}")
    if _current_assets(cache_dir()) is None and not (shutil.which("apt-get") and shutil.which("dpkg")):
        return False, "the vcan VM kernel comes from apt (Debian/Ubuntu host needed)"
    return True, ""


# --------------------------------------------------------------------------
# Running a command in the VM
# --------------------------------------------------------------------------

def qemu_command(assets: Path, job: Path, memory_mb: int = 1024, smp: int = 2) -> list[str]:
    qemu = _find_qemu() or "qemu-system-x86_64"
    accel = os.environ.get("TRIKE_VCAN_VM_ACCEL", "tcg")
    # passthrough keeps ownership as root; as a user 'none' ignores chown failures.
    model = "passthrough" if _is_root() else "none"
    cmdline = ["console=ttyS0", "panic=-1", "quiet", f"trike_job={job}"]
    if os.environ.get("TRIKE_VCAN_VM_9P"):  # e.g. cache=none, for debugging
        cmdline.append(f"trike_9p={os.environ['TRIKE_VCAN_VM_9P']}")
    return [
        qemu, "-accel", accel, "-cpu", "max" if accel == "tcg" else "host",
        "-m", str(memory_mb), "-smp", str(smp),
        "-nographic", "-monitor", "none", "-no-reboot", "-nic", "none",
        "-kernel", str(assets / _manifest(assets).get("boot_image", "vmlinuz")),
        "-initrd", str(assets / "initramfs.cpio.gz"),
        "-append", " ".join(cmdline),
        "-fsdev", f"local,id=r,path=/,security_model={model},multidevs=remap",
        "-device", "virtio-9p-pci,fsdev=r,mount_tag=hostroot",
        "-fsdev", f"local,id=j,path={job},security_model={model}",
        "-device", "virtio-9p-pci,fsdev=j,mount_tag=trikejob",
    ]


class _Tail(threading.Thread):
    """Copy what is appended to ``path`` to ``out`` until stopped."""

    def __init__(self, path: Path, out: BinaryIO | None):
        super().__init__(daemon=True)
        self.path, self.out, self.pos = path, out, 0
        self._stop_ev = threading.Event()

    def pump(self) -> None:
        try:
            with open(self.path, "rb") as f:
                f.seek(self.pos)
                data = f.read()
        except OSError:
            return
        if data:
            self.pos += len(data)
            if self.out is not None:
                self.out.write(data)
                self.out.flush()

    def run(self) -> None:
        while not self._stop_ev.wait(0.2):
            self.pump()

    def stop(self) -> None:
        self._stop_ev.set()
        self.join()
        self.pump()


def _binary(stream) -> BinaryIO | None:
    if stream is None:
        return None
    return getattr(stream, "buffer", stream)


def run_in_vm(argv: list[str], timeout: float = DEFAULT_TIMEOUT, cwd: Path | None = None, *,
              stdout: BinaryIO | None = None, stderr: BinaryIO | None = None,
              console: BinaryIO | None = None, progress: Progress | None = None,
              extra_env: dict[str, str] | None = None, memory_mb: int | None = None,
              smp: int | None = None) -> int:
    """Boot the vcan VM once, run ``argv`` in ``cwd`` inside it, return its exit status.

    The command's stdout/stderr are streamed to ``stdout``/``stderr``
    (binary streams, default: ours); the serial console (kernel and init
    messages) goes to ``console`` if given.  Raises :class:`VcanVMError`
    if the VM cannot be set up, does not boot, or the command exceeds
    ``timeout`` seconds (``exit_code`` 124 then, else 125).
    """
    if not argv:
        raise ValueError("run_in_vm: empty command")
    cwd = Path(cwd or Path.cwd()).resolve()
    say: Progress = progress or (lambda s: print(s, file=sys.stderr, flush=True))
    out = stdout if stdout is not None else _binary(sys.stdout)
    err = stderr if stderr is not None else _binary(sys.stderr)
    assets = ensure_vm_assets(say)
    # The job directory must be visible at the same path inside (host / is shared).
    job = Path(tempfile.mkdtemp(prefix="trike-vcan-vm-")).resolve()
    if any(c.isspace() or c in ",\"'" for c in str(job)):
        shutil.rmtree(job, ignore_errors=True)
        raise VcanVMError(f"temporary directory path {job!r} has whitespace, quotes or commas "
                          "(set TMPDIR to a plain path)")
    ok = False
    try:
        (job / "tmp").mkdir()
        for n in ("stdout", "stderr"):
            (job / n).touch()
        env = vm_environment(extra_env, job)
        (job / "stage2.sh").write_text(build_stage2_script(argv, cwd, env, job))
        (job / "stage2.sh").chmod(0o755)
        cmd = qemu_command(assets, job,
                           memory_mb or int(os.environ.get("TRIKE_VCAN_VM_MEM", "1024")),
                           smp or int(os.environ.get("TRIKE_VCAN_VM_SMP", "2")))
        (job / "qemu.cmd").write_text(shlex.join(cmd) + "\n")
        kver = _manifest(assets).get("kernel_release", "?")
        say(f"vcan-vm: booting Linux {kver} in QEMU (tcg), running: {shlex.join(argv)}")
        rc = _supervise(cmd, job, timeout, out, err, console, say)
        ok = True
        return rc
    finally:
        if ok or os.environ.get("TRIKE_VCAN_VM_KEEP") != "1":
            shutil.rmtree(job, ignore_errors=True)


def _supervise(cmd: list[str], job: Path, timeout: float, out: BinaryIO | None,
               err: BinaryIO | None, console: BinaryIO | None, say: Progress) -> int:
    t0 = time.monotonic()
    log = open(job / "console.log", "wb")
    proc = subprocess.Popen(cmd, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, start_new_session=True)
    events: dict[str, float] = {}

    def read_console() -> None:
        assert proc.stdout is not None
        for line in iter(proc.stdout.readline, b""):
            log.write(line)
            log.flush()
            if console is not None:
                console.write(line)
                console.flush()
            text = line.decode("utf-8", "replace")
            for key in ("stage1", "ready", "done", "FAILED", "warning"):
                if f"{MARKER} {key}" in text:
                    events.setdefault(key, time.monotonic() - t0)
                    if key in ("FAILED", "warning"):
                        say(text.strip())

    reader = threading.Thread(target=read_console, daemon=True)
    reader.start()
    tails = [_Tail(job / "stdout", out), _Tail(job / "stderr", err)]
    for t in tails:
        t.start()
    boot_limit = min(timeout, BOOT_TIMEOUT)
    failure: VcanVMError | None = None
    try:
        while proc.poll() is None:
            now = time.monotonic() - t0
            if "stage1" not in events and now > boot_limit:
                failure = VcanVMError(f"the vcan VM did not boot within {boot_limit:.0f} s")
                break
            if now > timeout:
                failure = VcanVMError(f"the command did not finish within --timeout {timeout:g} s",
                                      EXIT_TIMEOUT)
                break
            time.sleep(0.1)
    except BaseException:
        _kill(proc)
        raise
    finally:
        if proc.poll() is None:
            _kill(proc)
        reader.join(5)
        for t in tails:
            t.stop()
        log.close()
    total = time.monotonic() - t0
    status = job / "status"
    if failure is None and status.is_file():
        rc = int(status.read_text().strip() or EXIT_VM_ERROR)
        boot = events.get("ready")
        say(f"vcan-vm: exit status {rc} (boot {boot:.1f} s, total {total:.1f} s)" if boot
            else f"vcan-vm: exit status {rc} (total {total:.1f} s)")
        return rc
    if failure is None:
        failure = VcanVMError(f"the vcan VM stopped without reporting an exit status "
                              f"(qemu exit {proc.returncode})")
    text = re.sub(r"\x1b(\[[0-9;?]*[A-Za-z]|c)", "", (job / "console.log").read_bytes().decode("utf-8", "replace"))
    tail = text.splitlines()[-40:]
    failure.args = (failure.args[0] + "\n--- VM console (last lines) ---\n" + "\n".join(tail)
                    + f"\n--- qemu: {(job / 'qemu.cmd').read_text().strip()}",)
    raise failure


def _kill(proc: subprocess.Popen) -> None:
    try:
        os.killpg(proc.pid, 15)
        proc.wait(5)
    except (ProcessLookupError, subprocess.TimeoutExpired):
        with contextlib.suppress(ProcessLookupError):
            os.killpg(proc.pid, 9)
        proc.wait()


# --------------------------------------------------------------------------
# CLI: trike vcan-vm
# --------------------------------------------------------------------------

DESCRIPTION = """\
Run CMD inside a small QEMU virtual machine whose Linux kernel has SocketCAN
vcan, for machines (containers, CI) whose own kernel lacks CAN.  The VM sees
the host's whole filesystem, runs CMD in the current directory with the same
PATH/HOME/VIRTUAL_ENV/PYTHONPATH/CI/REQUIRE_VCAN (and TRIKE_IN_VCAN_VM=1),
with vcan0 already up.  CMD's output streams back; its exit status is ours
(124: --timeout hit, 125: the VM failed).  Software emulation: boots in a few
seconds, but Python runs ~20-40x slower inside.
"""

EPILOG = """\
examples:
  trike vcan-vm -- ip -details link show vcan0
  trike vcan-vm -- sh -c 'candump -L -n 1 vcan0 & sleep 1; cansend vcan0 123#DEADBEEF; wait'
  trike vcan-vm --timeout 900 -- .venv/bin/python -m pytest -m vcan
  trike vcan-vm --setup-only        # fetch the kernel, build the initramfs

first use installs qemu-system-x86, busybox-static and can-utils with apt-get
(when root; otherwise it says what to install) and caches the Debian kernel
in ~/.cache/trike-vcan-vm/.  `pytest` uses this VM by itself for the tests
marked vcan when vcan0 cannot be created here.
"""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.description = DESCRIPTION
    parser.epilog = EPILOG
    parser.formatter_class = argparse.RawDescriptionHelpFormatter
    from tools.cli_args import positive
    parser.add_argument("--timeout", type=positive("s"), default=DEFAULT_TIMEOUT, metavar="S",
                        help=f"kill the VM after S seconds (default {DEFAULT_TIMEOUT:g})")
    parser.add_argument("--setup-only", action="store_true",
                        help="only fetch/build/cache the VM assets, then exit")
    parser.add_argument("--console", action="store_true",
                        help="also stream the VM's serial console (kernel/init messages)")
    parser.add_argument("--quiet", action="store_true", help="no progress lines on stderr (errors still are)")
    parser.add_argument("cmd", nargs=argparse.REMAINDER, metavar="-- CMD ...",
                        help="the command to run inside the VM")


def run(args: argparse.Namespace) -> int:
    cmd = list(args.cmd)
    if cmd[:1] == ["--"]:
        cmd = cmd[1:]
    from tools.progress import Progress as ProgressLines
    bar = ProgressLines("vcan-vm", quiet=getattr(args, "quiet", False))
    say: Progress = bar.message                                       # the one progress convention
    shout: Progress = lambda s: print(s, file=sys.stderr, flush=True)  # noqa: E731  (errors: always)
    try:
        if args.setup_only:
            assets = ensure_vm_assets(say)
            say(f"vcan-vm: assets ready in {assets}")
            return 0
        if not cmd:
            shout("trike vcan-vm: no command given (usage: trike vcan-vm [--timeout S] -- CMD ...)")
            return 2
        return run_in_vm(cmd, args.timeout, Path.cwd(), progress=say,
                         console=_binary(sys.stderr) if args.console else None)
    except VcanVMError as e:
        shout(f"trike vcan-vm: error: {e}")
        return e.exit_code
    except KeyboardInterrupt:
        return 130


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="trike vcan-vm")
    add_arguments(parser)
    return run(parser.parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
