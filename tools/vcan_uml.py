"""Run a command inside a user-mode-linux (UML) kernel that has vcan interfaces.

Why: the project's SocketCAN code needs a real Linux CAN stack (AF_CAN sockets,
vcan devices, can-utils), but many CI and development hosts run kernels without
AF_CAN and cannot create vcan0.  Debian's ``user-mode-linux`` package ships a
kernel that runs as an ordinary process, plus CAN modules for it.  This tool
boots that kernel with the host filesystem as its root (hostfs), loads
can/can-raw/can-bcm/can-dev/vcan, brings the interfaces up (txqueuelen 1000)
and runs one command inside, in the caller's working directory and environment
(plus ``HIL_IN_UML=1``).  The command's stdout and stderr go to files in a
host run directory that the guest sees under the same path; the host follows
those files live and returns them, so the console is only used for kernel
diagnostics.  The guest powers itself off with sysrq "o" when the command ends.

The guest is a separate kernel: everything started inside (python, candump,
cansend) shares that kernel's vcan interfaces, and nothing on the host does.

Guest layout: / is the host's / (read-write), /proc, /sys, /dev (devtmpfs),
/dev/pts and /dev/shm are the guest's own, /tmp and /run are guest tmpfs.  The
run directory, the working directory and $VIRTUAL_ENV stay visible at their
host paths even when they live under /tmp or /run; other host files under
those two directories are hidden inside the guest.

Command line (exit status is the command's, 124 on timeout, 125 when the tool
itself fails, e.g. no UML kernel):

    python tools/vcan_uml.py [--timeout S] [--iface vcan1 ...] [--mem 1024M]
                             [--always-uml] -- CMD ARGS...

vcan0 is always created; each ``--iface`` adds one more vcan interface.  When
this host kernel already has AF_CAN and all the interfaces exist, the command
runs directly on the host (no UML, HIL_IN_UML unset) unless ``--always-uml``.

Python API: ``run_in_uml()`` always boots UML, ``run_with_vcan()`` picks like
the command line does, ``uml_available()`` and ``host_has_af_can()`` tell what
this host can do.  ``HIL_UML_KERNEL`` overrides the kernel binary
(default: linux.uml on PATH, else /usr/bin/linux.uml) and ``HIL_UML_MODULES``
the module directory (default: /usr/lib/uml/modules/<kernel version>).

Hosts with AMX (Intel Sapphire Rapids and later): the UML 6.1 kernel passes a
fixed 2696-byte buffer to ptrace(PTRACE_SETREGSET, NT_X86_XSTATE), the host
kernel demands its full 11008-byte XSAVE size and returns EFAULT, and the guest
panics as soon as init starts ("ptrace set fp regs failed, errno = 14").  On
such hosts the tool starts UML under a seccomp filter that makes the xstate
regset calls fail, so UML falls back to FXSAVE register handling.  FXSAVE
covers x87/SSE only: the upper halves of AVX/AVX-512 registers are lost
whenever a guest process takes a page fault, which corrupts AVX code.  The tool
therefore switches glibc, NumPy, OpenBLAS and OpenSSL to their SSE code paths
inside the guest (GLIBC_TUNABLES, NPY_DISABLE_CPU_FEATURES, OPENBLAS_CORETYPE,
OPENSSL_ia32cap).  Other native code that picks AVX at run time is not
covered and must not be trusted with numeric results in the guest on AMX hosts.
"""

from __future__ import annotations

import argparse
import codecs
import ctypes
import functools
import os
import shlex
import shutil
import signal
import socket
import struct
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import TextIO

DEFAULT_KERNEL = "/usr/bin/linux.uml"
MODULES_ROOT = Path("/usr/lib/uml/modules")
# Load order matters: vcan needs can-dev, the protocols need can.
CAN_MODULES = (
    "kernel/net/can/can.ko",
    "kernel/net/can/can-raw.ko",
    "kernel/net/can/can-bcm.ko",
    "kernel/drivers/net/can/dev/can-dev.ko",
    "kernel/drivers/net/can/vcan.ko",
)
GUEST_HOST_TOOLS = ("mount", "mountpoint", "insmod", "ip")
SYSTEM_PATH = "/usr/sbin:/usr/bin:/sbin:/bin"
GUEST_TMPFS_DIRS = ("/tmp", "/run")
DEFAULT_TIMEOUT_S = 300.0
DEFAULT_MEM = "1024M"
TXQUEUELEN = 1000
EXIT_TIMEOUT = 124
EXIT_TOOL_ERROR = 125
POLL_INTERVAL_S = 0.05
TERMINATE_GRACE_S = 3.0

# SSE-only settings for guests that run with FXSAVE register handling (AMX hosts).
FXSAVE_GLIBC_TUNABLES = (
    "glibc.cpu.hwcaps=-AVX,-AVX2,-FMA,-AVX512F,-AVX512VL,-AVX512BW,-AVX512DQ,"
    "-AVX512CD,-AVX_Fast_Unaligned_Load"
)
FXSAVE_ENV_DEFAULTS = {
    "OPENBLAS_CORETYPE": "Nehalem",
    "OPENSSL_ia32cap": "~0x1000000000000000:0",
}
NUMPY_DISPATCH_PROBE = """
try:
    from numpy._core import _multiarray_umath as umath
except ImportError:
    from numpy.core import _multiarray_umath as umath
print(" ".join(umath.__cpu_dispatch__))
"""


class UmlError(RuntimeError):
    """The tool could not run the command (as opposed to the command failing)."""


class UmlUnavailable(UmlError):
    """This host cannot boot the UML kernel: binary, modules or tools missing."""


class UmlResult(subprocess.CompletedProcess):
    """A CompletedProcess with text output plus how the run went.

    timed_out: the time limit stopped the run (returncode is then 124);
    in_uml: the command ran in the UML guest rather than on the host;
    boot_seconds: from starting the kernel until the guest was ready to run
    the command (None on the host or when the guest never got there).
    """

    def __init__(self, args, returncode, stdout, stderr, *, timed_out, in_uml, boot_seconds):
        super().__init__(args, returncode, stdout, stderr)
        self.timed_out = timed_out
        self.in_uml = in_uml
        self.boot_seconds = boot_seconds


@dataclass(frozen=True)
class UmlKernel:
    """A usable UML kernel binary and its module directory."""

    path: Path
    version: str
    modules_dir: Path

    def module_paths(self) -> list[Path]:
        return [self.modules_dir / module for module in CAN_MODULES]


def host_has_af_can() -> bool:
    """True when this kernel can open a raw CAN socket."""
    if not hasattr(socket, "AF_CAN"):
        return False
    try:
        socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW).close()
    except OSError:
        return False
    return True


def host_has_ifaces(ifaces) -> bool:
    """True when every named network interface exists in this kernel."""
    return all(Path("/sys/class/net", iface).exists() for iface in ifaces)


def host_runs_vcan_natively(ifaces=("vcan0",)) -> bool:
    """True when commands needing these vcan interfaces can run right here."""
    return host_has_af_can() and host_has_ifaces(ifaces)


def find_uml_kernel() -> UmlKernel:
    """Locate linux.uml and its CAN modules, or raise UmlUnavailable saying what is missing."""
    path = Path(os.environ.get("HIL_UML_KERNEL") or shutil.which("linux.uml") or DEFAULT_KERNEL)
    modules_override = os.environ.get("HIL_UML_MODULES")
    return _find_uml_kernel(path, modules_override)


@functools.cache
def _find_uml_kernel(path: Path, modules_override: str | None) -> UmlKernel:
    install_hint = (
        "install the packages with: apt-get install user-mode-linux kmod can-utils iproute2"
    )
    if not (path.is_file() and os.access(path, os.X_OK)):
        raise UmlUnavailable(
            f"user-mode-linux kernel {path} not found or not executable; {install_hint}"
        )
    try:
        version = subprocess.run(
            [str(path), "--version"], capture_output=True, text=True, timeout=30, check=True
        ).stdout.strip()
    except (OSError, subprocess.SubprocessError) as error:
        raise UmlUnavailable(f"{path} --version failed: {error}") from error
    modules_dir = Path(modules_override) if modules_override else MODULES_ROOT / version
    missing = [
        str(module) for module in (modules_dir / m for m in CAN_MODULES) if not module.is_file()
    ]
    if missing:
        available = sorted(p.name for p in MODULES_ROOT.glob("*")) if MODULES_ROOT.is_dir() else []
        raise UmlUnavailable(
            f"CAN modules for UML kernel {version} missing: {', '.join(missing)} "
            f"(module versions present under {MODULES_ROOT}: {available or 'none'}); {install_hint}"
        )
    missing_tools = [
        tool for tool in GUEST_HOST_TOOLS if shutil.which(tool, path=SYSTEM_PATH) is None
    ]
    if missing_tools:
        raise UmlUnavailable(
            f"tools the guest needs are missing on this host: {', '.join(missing_tools)}; "
            f"{install_hint}"
        )
    return UmlKernel(path, version, modules_dir)


def uml_available() -> tuple[bool, str]:
    """(True, description) when run_in_uml can work here, else (False, why not)."""
    try:
        kernel = find_uml_kernel()
    except UmlUnavailable as error:
        return False, str(error)
    mode = ", FXSAVE mode for this AMX host" if host_needs_fxsave_mode() else ""
    return True, f"user-mode-linux {kernel.version} at {kernel.path}{mode}"


def host_needs_fxsave_mode() -> bool:
    """True on AMX hosts, whose XSAVE area is larger than UML 6.1's fixed buffer."""
    try:
        cpuinfo = Path("/proc/cpuinfo").read_text()
    except OSError:
        return False
    return any(line.startswith("flags") and " amx_tile" in line for line in cpuinfo.splitlines())


def run_with_vcan(
    argv,
    timeout_s=DEFAULT_TIMEOUT_S,
    ifaces=("vcan0",),
    cwd=None,
    env=None,
    *,
    always_uml=False,
    mem=DEFAULT_MEM,
    stdout=None,
    stderr=None,
) -> UmlResult:
    """Run argv directly when this kernel has AF_CAN and the interfaces, else inside UML."""
    if not always_uml and host_runs_vcan_natively(ifaces):
        return _run_on_host(argv, timeout_s, cwd, env, stdout, stderr)
    return run_in_uml(argv, timeout_s, ifaces, cwd, env, mem=mem, stdout=stdout, stderr=stderr)


def run_in_uml(
    argv,
    timeout_s=DEFAULT_TIMEOUT_S,
    ifaces=("vcan0",),
    cwd=None,
    env=None,
    *,
    mem=DEFAULT_MEM,
    stdout=None,
    stderr=None,
) -> UmlResult:
    """Boot UML with vcan interfaces up, run argv inside, power off, return its exit code and
    output.

    stdout/stderr, when given, are text streams that receive the guest
    command's output while it runs.  Raises UmlUnavailable when UML cannot be
    booted here and UmlError when the guest failed before reporting an exit code.
    """
    kernel = find_uml_kernel()
    argv = [str(arg) for arg in argv]
    cwd = os.path.realpath(cwd or os.getcwd())
    guest_env = dict(os.environ if env is None else env)
    guest_env["HIL_IN_UML"] = "1"
    fxsave_mode = host_needs_fxsave_mode()
    if fxsave_mode:
        _add_sse_only_settings(guest_env)
    run_dir = Path(tempfile.mkdtemp(prefix="vcan-uml-"))
    try:
        files = {
            name: run_dir / name
            for name in ("stdout", "stderr", "exit_code", "setup.log", "console.log")
        }
        for path in files.values():
            path.touch()
        init = run_dir / "init"
        init.write_text(_guest_init_script(run_dir, kernel, ifaces, argv, cwd, guest_env))
        init.chmod(0o755)
        command = [
            str(kernel.path),
            f"mem={mem}",
            "root=/dev/root",
            "rootfstype=hostfs",
            "rootflags=/",
            "rw",
            f"init={init}",
            "con=null",
            "con0=fd:0,fd:1",
            "ssl=null",
            f"uml_dir={run_dir}",
            "quiet",
        ]
        if fxsave_mode:
            command.append(
                f"GLIBC_TUNABLES={guest_env['GLIBC_TUNABLES']}"
            )  # for init and the setup tools
        started_at = time.time()
        with open(files["console.log"], "wb") as console:
            process = subprocess.Popen(
                command,
                stdin=subprocess.DEVNULL,
                stdout=console,
                stderr=subprocess.STDOUT,
                start_new_session=True,
                preexec_fn=XstateRegsetBlocker() if fxsave_mode else None,
            )
            out, err, timed_out = _supervise(
                process, files["stdout"], files["stderr"], stdout, stderr, timeout_s
            )
        ready = (
            run_dir / "ready"
        )  # written by the guest, stamped by the host clock, when setup is done
        boot_seconds = ready.stat().st_mtime - started_at if ready.exists() else None
        exit_code = files["exit_code"].read_text().strip()
        if timed_out:
            return UmlResult(
                argv, EXIT_TIMEOUT, out, err, timed_out=True, in_uml=True, boot_seconds=boot_seconds
            )
        if not exit_code:
            raise UmlError(
                f"the UML guest stopped (kernel exit status {process.returncode}) without running "
                "the command.\n"
                f"--- guest setup log ---\n{_tail(files['setup.log'])}\n"
                f"--- kernel console ---\n{_tail(files['console.log'])}"
            )
        return UmlResult(
            argv, int(exit_code), out, err, timed_out=False, in_uml=True, boot_seconds=boot_seconds
        )
    finally:
        shutil.rmtree(run_dir, ignore_errors=True)


def _run_on_host(argv, timeout_s, cwd, env, stdout, stderr) -> UmlResult:
    """Run argv as a host process with the same output capture and time limit as in UML."""
    argv = [str(arg) for arg in argv]
    with tempfile.TemporaryDirectory(prefix="vcan-host-") as run_dir:
        out_path, err_path = Path(run_dir, "stdout"), Path(run_dir, "stderr")
        with open(out_path, "wb") as out_file, open(err_path, "wb") as err_file:
            process = subprocess.Popen(
                argv,
                cwd=cwd,
                env=env,
                stdin=subprocess.DEVNULL,
                stdout=out_file,
                stderr=err_file,
                start_new_session=True,
            )
        out, err, timed_out = _supervise(process, out_path, err_path, stdout, stderr, timeout_s)
    returncode = EXIT_TIMEOUT if timed_out else _shell_style_status(process.returncode)
    return UmlResult(
        argv, returncode, out, err, timed_out=timed_out, in_uml=False, boot_seconds=None
    )


def _shell_style_status(returncode: int) -> int:
    """Map Popen's -N for 'killed by signal N' to the shell's 128+N."""
    return 128 - returncode if returncode < 0 else returncode


def _supervise(process, out_path, err_path, out_stream, err_stream, timeout_s):
    """Follow the output files until the process ends or the time limit is up, then stop its
    processes.

    Returns (stdout text, stderr text, timed out?).
    """
    deadline = time.monotonic() + timeout_s
    followers = [_FileFollower(out_path, out_stream), _FileFollower(err_path, err_stream)]
    timed_out = False
    try:
        while process.poll() is None:
            for follower in followers:
                follower.poll()
            if time.monotonic() >= deadline:
                timed_out = True
                break
            time.sleep(POLL_INTERVAL_S)
    finally:
        _stop_process_tree(process)
    out, err = (follower.finish() for follower in followers)
    return out, err, timed_out


def _stop_process_tree(process) -> None:
    """End the process and everything in the process group it leads.

    UML answers SIGTERM by killing and reaping its helpers and its host
    process per guest process; SIGKILL for the whole group is the fallback.
    """
    if process.poll() is None:
        process.terminate()
        try:
            process.wait(TERMINATE_GRACE_S)
        except subprocess.TimeoutExpired:
            pass
    try:
        os.killpg(process.pid, signal.SIGKILL)
    except ProcessLookupError:
        pass
    process.wait()


class _FileFollower:
    """Reads what another process appends to a file and echoes it to a text stream."""

    def __init__(self, path: Path, echo_to: TextIO | None):
        self._file = open(path, "rb")
        self._echo_to = echo_to
        self._decoder = codecs.getincrementaldecoder("utf-8")(errors="replace")
        self._chunks: list[str] = []

    def poll(self, final: bool = False) -> None:
        text = self._decoder.decode(self._file.read(), final)
        if text:
            self._chunks.append(text)
            if self._echo_to is not None:
                self._echo_to.write(text)
                self._echo_to.flush()

    def finish(self) -> str:
        self.poll(final=True)
        self._file.close()
        return "".join(self._chunks)


def _tail(path: Path, max_chars: int = 4000) -> str:
    text = path.read_text(errors="replace")
    return text[-max_chars:] if text else "(empty)"


def _guest_init_script(run_dir: Path, kernel: UmlKernel, ifaces, argv, cwd: str, env: dict) -> str:
    """The shell script the guest kernel runs as PID 1."""
    q = shlex.quote
    kept_visible = _paths_hidden_by_guest_tmpfs([str(run_dir), cwd, env.get("VIRTUAL_ENV", "")])
    lines = [
        "#!/bin/sh",
        "# PID 1 of a user-mode-linux guest, written by tools/vcan_uml.py.",
        f"PATH={SYSTEM_PATH}; export PATH",
        f"RUN={q(str(run_dir))}",
        "power_off() { sync; echo o > /proc/sysrq-trigger; while :; do sleep 1; done; }",
        "trap power_off EXIT",
        'exec >>"$RUN/setup.log" 2>&1',
        "set -eux",
        "mount -t proc proc /proc",
        "mount -t sysfs sysfs /sys",
        "mountpoint -q /dev || mount -t devtmpfs devtmpfs /dev",
        "mkdir -p /dev/pts /dev/shm",
        "mount -t devpts -o gid=5,mode=620,ptmxmode=666 devpts /dev/pts",
        "mount -t tmpfs -o mode=1777 tmpfs /dev/shm",
        "mount -t tmpfs -o mode=1777 tmpfs /tmp",
        "mount -t tmpfs -o mode=755 tmpfs /run",
    ]
    for path in kept_visible:
        lines.append(f"mkdir -p {q(path)} && mount -t hostfs hostfs {q(path)} -o {q(path)}")
    tmpdir = env.get("TMPDIR")
    if tmpdir and _is_within(os.path.realpath(tmpdir), GUEST_TMPFS_DIRS):
        lines.append(f"mkdir -p {q(tmpdir)}")  # an empty one on the guest tmpfs
    lines += [f"insmod {q(str(module))}" for module in kernel.module_paths()]
    lines.append("ip link set dev lo up")
    for iface in ifaces:
        lines.append(f"ip link add dev {q(iface)} type vcan")
        lines.append(f"ip link set dev {q(iface)} txqueuelen {TXQUEUELEN} up")
    assignments = " ".join(q(f"{name}={value}") for name, value in env.items())
    lines += [
        "set +eux",
        ': > "$RUN/ready"',
        f"(cd {q(cwd)} && exec env -i {assignments} {shlex.join(argv)}) "
        '</dev/null >"$RUN/stdout" 2>"$RUN/stderr"',
        'echo $? > "$RUN/exit_code"',
    ]
    return "\n".join(lines) + "\n"


def _paths_hidden_by_guest_tmpfs(paths) -> list[str]:
    """The given paths that the guest's /tmp or /run tmpfs would hide, outermost first, none
    nested."""
    outermost: list[str] = []
    for path in sorted({os.path.realpath(p) for p in paths if p}, key=len):
        if _is_within(path, GUEST_TMPFS_DIRS) and not _is_within(path, outermost):
            outermost.append(path)
    return outermost


def _is_within(path: str, tops) -> bool:
    return any(path == top or path.startswith(top + "/") for top in tops)


def _add_sse_only_settings(env: dict) -> None:
    """Make glibc, NumPy, OpenBLAS and OpenSSL avoid AVX (whose state FXSAVE mode loses)."""
    tunables = env.get("GLIBC_TUNABLES")
    env["GLIBC_TUNABLES"] = (
        f"{tunables}:{FXSAVE_GLIBC_TUNABLES}" if tunables else FXSAVE_GLIBC_TUNABLES
    )
    for name, value in FXSAVE_ENV_DEFAULTS.items():
        env.setdefault(name, value)
    numpy_features = _numpy_dispatched_features(sys.executable)
    if numpy_features:
        env.setdefault("NPY_DISABLE_CPU_FEATURES", numpy_features)


@functools.cache
def _numpy_dispatched_features(python: str) -> str:
    """The run-time dispatched CPU features of the NumPy this interpreter imports ('' without
    NumPy).

    Disabling exactly these leaves NumPy on its baseline (SSE) code; the names
    differ between NumPy versions and unknown names make NumPy warn.  The
    interpreter running this tool stands in for the guest command's: in the
    intended use both are the project's virtualenv Python.
    """
    try:
        probe = subprocess.run(
            [python, "-c", NUMPY_DISPATCH_PROBE], capture_output=True, text=True, timeout=60
        )
    except (OSError, subprocess.SubprocessError):
        return ""
    return probe.stdout.strip() if probe.returncode == 0 else ""


class XstateRegsetBlocker:
    """A preexec_fn that makes ptrace(PTRACE_GETREGSET/SETREGSET, NT_X86_XSTATE) fail with EIO.

    UML then believes the host has no xstate regset and uses PTRACE_GETFPREGS
    and PTRACE_SETFPREGS, which work on every x86-64 host.  The seccomp filter
    is built in the parent, so the forked child only makes two prctl calls.
    """

    PR_SET_NO_NEW_PRIVS, PR_SET_SECCOMP, SECCOMP_MODE_FILTER = 38, 22, 2

    class SockFprog(ctypes.Structure):
        _fields_ = [("len", ctypes.c_ushort), ("filter", ctypes.c_void_p)]

    def __init__(self):
        ld_word, jump_if_equal, ret = 0x20, 0x15, 0x06  # BPF_LD|W|ABS, BPF_JMP|JEQ|K, BPF_RET|K
        allow, fail_eio = 0x7FFF0000, 0x00050000 | 5  # SECCOMP_RET_ALLOW, SECCOMP_RET_ERRNO|EIO
        audit_arch_x86_64, nr_ptrace = 0xC000003E, 101
        getregset, setregset, nt_x86_xstate = 0x4204, 0x4205, 0x202
        # (code, jump if true, jump if false, operand); seccomp_data offsets:
        # nr 0, arch 4, args[0] 16, args[2] 32 (low 32 bits).
        program = [
            (ld_word, 0, 0, 4),
            (jump_if_equal, 0, 7, audit_arch_x86_64),  # other arch -> allow
            (ld_word, 0, 0, 0),
            (jump_if_equal, 0, 5, nr_ptrace),  # other syscall -> allow
            (ld_word, 0, 0, 16),
            (jump_if_equal, 1, 0, getregset),  # -> check the regset
            (jump_if_equal, 0, 2, setregset),  # other request -> allow
            (ld_word, 0, 0, 32),
            (jump_if_equal, 1, 0, nt_x86_xstate),  # xstate -> fail
            (ret, 0, 0, allow),
            (ret, 0, 0, fail_eio),
        ]
        self._filter = ctypes.create_string_buffer(
            b"".join(struct.pack("HBBI", *insn) for insn in program)
        )
        self._fprog = self.SockFprog(len(program), ctypes.addressof(self._filter))
        self._prctl = ctypes.CDLL(None, use_errno=True).prctl

    def __call__(self) -> None:
        if (
            self._prctl(self.PR_SET_NO_NEW_PRIVS, 1, 0, 0, 0) != 0
            or self._prctl(
                self.PR_SET_SECCOMP, self.SECCOMP_MODE_FILTER, ctypes.byref(self._fprog), 0, 0
            )
            != 0
        ):
            raise OSError(ctypes.get_errno(), "installing the xstate seccomp filter for UML failed")


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(
        description="Run a command inside a user-mode-linux kernel with vcan0 (and more vcan "
        "interfaces) up.",
        epilog="Exit status: the command's; 124 on timeout; 125 when the tool itself fails.",
    )
    parser.add_argument(
        "--timeout",
        type=float,
        default=DEFAULT_TIMEOUT_S,
        metavar="S",
        help=f"kill the guest after S seconds (default {DEFAULT_TIMEOUT_S:g})",
    )
    parser.add_argument(
        "--iface",
        action="append",
        default=[],
        metavar="NAME",
        help="create another vcan interface besides vcan0 (repeatable)",
    )
    parser.add_argument("--mem", default=DEFAULT_MEM, help=f"guest memory (default {DEFAULT_MEM})")
    parser.add_argument(
        "--always-uml",
        action="store_true",
        help="boot UML even when this kernel already has AF_CAN and the interfaces",
    )
    parser.add_argument("command", nargs=argparse.REMAINDER, help="-- CMD ARGS...")
    args = parser.parse_args(argv)
    command = args.command[1:] if args.command[:1] == ["--"] else args.command
    if not command:
        parser.error("no command given (put it after --)")
    ifaces = list(dict.fromkeys(["vcan0", *args.iface]))
    try:
        result = run_with_vcan(
            command,
            args.timeout,
            ifaces,
            always_uml=args.always_uml,
            mem=args.mem,
            stdout=sys.stdout,
            stderr=sys.stderr,
        )
    except UmlError as error:
        print(f"vcan_uml: error: {error}", file=sys.stderr)
        return EXIT_TOOL_ERROR
    if result.timed_out:
        where = "in user-mode-linux" if result.in_uml else "on the host"
        phase = (
            "while booting"
            if result.in_uml and result.boot_seconds is None
            else "while the command ran"
        )
        print(
            f"vcan_uml: timed out after {args.timeout:g} s {phase} ({where}); "
            "stopped it and every process it started",
            file=sys.stderr,
        )
    return result.returncode


if __name__ == "__main__":
    sys.exit(main())
