"""The credentials file of authenticated telemetry control (Zenoh user-password authentication).

Format: one ``user:password`` line per user, blank lines allowed, nothing else
(Zenoh reads the same file as its ``transport/auth/usrpwd/dictionary_file``
and, in 1.10.2, refuses comment lines and splits on ``=``). A user name is
1 to 64 of ``A-Z a-z 0-9 _ . -``; a password is 8 to 128 printable ASCII
characters without blanks and without ``=`` (Zenoh trims blanks, so a
password starting with one would never match).

The daemon's file lists every user who may connect to its control endpoint;
a client's file holds its own line (or several: the client picks one with
``user``). Either way the file must be a regular file owned by the user
running the program and readable by nobody else (mode 0600 or stricter):
the passwords are the only thing standing between a local process and the
control queryables, unlike a Zenoh ID, which any process can claim and which
shows in ``ps``. Errors never echo a password.
"""

from __future__ import annotations

import os
import re
import stat
from pathlib import Path

from hil.config import ConfigError

_USER = re.compile(r"^[A-Za-z0-9_.\-]{1,64}$")
_PASSWORD = re.compile(r"^[!-<>-~]{8,128}$")  # printable ASCII, no blank, no '='
FORMAT = (
    "one user:password line per user (user: 1-64 of A-Z a-z 0-9 _ . -; password: 8-128 "
    "printable ASCII characters, no blanks, no '=')"
)


def load_credentials(path: str | os.PathLike) -> dict[str, str]:
    """Users and passwords of ``path`` after the ownership, mode and format checks.

    ConfigError names the file, the key (``owner``, ``mode``, ``line N``) and what is
    accepted; the file is only read once it is known to be private.
    """
    path = Path(path)
    try:
        info = os.stat(path)
    except FileNotFoundError:
        raise ConfigError(path, "-", "credentials file not found") from None
    except OSError as err:
        raise ConfigError(path, "-", f"cannot read the credentials file: {err.strerror}") from None
    if not stat.S_ISREG(info.st_mode):
        raise ConfigError(path, "-", "not a regular file; accepted: a file of " + FORMAT)
    if info.st_uid != os.geteuid():
        raise ConfigError(
            path,
            "owner",
            f"owned by uid {info.st_uid}, not by you (uid "
            f"{os.geteuid()}): its owner could change the "
            "passwords; use a copy you own, with chmod 600",
        )
    mode = stat.S_IMODE(info.st_mode)
    if mode & 0o077:
        raise ConfigError(
            path,
            "mode",
            f"mode {mode:04o} lets other users read or change the "
            "passwords; accepted: 0600 or stricter (run chmod 600 "
            f"{path})",
        )
    try:
        text = path.read_text(encoding="ascii")
    except UnicodeDecodeError:
        raise ConfigError(path, "-", "not ASCII; accepted: " + FORMAT) from None
    except OSError as err:
        raise ConfigError(path, "-", f"cannot read the credentials file: {err.strerror}") from None
    users: dict[str, str] = {}
    for number, line in enumerate(text.splitlines(), 1):
        if not line.strip():
            continue
        user, sep, password = line.partition(":")
        where = f"line {number}"
        if not sep or not _USER.match(user):
            raise ConfigError(path, where, "expected user:password; accepted: " + FORMAT)
        if not _PASSWORD.match(password):
            raise ConfigError(
                path, where, f"the password of user {user!r} is not accepted; accepted: " + FORMAT
            )
        if user in users:
            raise ConfigError(path, where, f"user {user!r} is listed twice")
        users[user] = password
    if not users:
        raise ConfigError(path, "-", "no user in the credentials file; accepted: " + FORMAT)
    return users
