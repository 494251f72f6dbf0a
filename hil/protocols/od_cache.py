"""EDS files parsed once per process; every caller gets a dictionary of its own.

canopen's EDS importer costs 20-120 ms a file (configparser plus one ODVariable per
entry), and a cell asks for the same files many times: each device builds its
ObjectStore from its kind's EDS, each driver gives canopen a RemoteNode with the same
file, the frame decoder reads it again, and a reused sweep worker repeats all of it
for every point. :func:`import_eds` parses a file once (keyed by its path, re-parsed
when its content changes) and hands out copies.

Why copies: a canopen ObjectDictionary is mutable (``add_object``, PDO maps and
defaults a user may edit), so two nodes must never share one. A copy is
``pickle.loads`` of the parsed dictionary's pickle: the same state ``copy.deepcopy``
would copy (both go through ``__reduce_ex__``), about 6x faster than deepcopy and
15-25x faster than a parse. The cache holds only the bytes, so no caller can change
what later callers get.

Node IDs: the template is parsed for node 0; canopen turns a ``$NODEID+x`` default
(or ParameterValue) of an integer entry into ``x + node_id`` and nothing else
depends on the node ID, so a copy for node N adds N to exactly those entries (and
sets ``od.node_id`` where the file has a [DeviceComissioning] section). A test
checks, file by file and node by node, that the result pickles to the same bytes as
a fresh ``canopen.import_od``.

Across processes (``hil up`` ready time: the six files of the default cell cost about
0.4 s of its start): a parsed template is also kept on disk, in the user cache
(:func:`cache_dir`: ``$HIL_CACHE_DIR/eds``, else ``$XDG_CACHE_HOME/hil-fieldbus/eds``), one
file per template, named by the SHA-256 of its key: the file's SHA-256, the template's
node ID mode, canopen's, Python's and pickle's versions and this cache's format. A file
is used only when its magic, the SHA-256 of its payload and the key written inside it
all match; anything else (a truncated or corrupt file, a stale one, a file that does not
unpickle) is a miss: the EDS is parsed as without a cache and the file written again
(write to a temporary file, then rename: a reader never sees half a file). A cache that
cannot be written (read-only home) only costs the parse. ``HIL_CACHE_DIR=off`` turns
it off. A test checks, for every shipped EDS, that a dictionary loaded from the disk
cache is the one canopen's parse gives.
"""

from __future__ import annotations

import hashlib
import io
import os
import pickle
import sys
import tempfile
import threading
from dataclasses import dataclass
from pathlib import Path

import canopen
from canopen.objectdictionary import ODArray, ODRecord, ODVariable
from canopen.objectdictionary.eds import import_eds as _canopen_import_eds

#: the node ID the template of a file is parsed for (relative defaults come out as x + 0)
TEMPLATE_NODE_ID = 0


@dataclass(frozen=True)
class _Template:
    digest: bytes  # SHA-256 of the file's text: a changed file is parsed again
    pickled: bytes  # the dictionary as parsed; unpickled for every caller
    #: (index, sub, attribute) of every entry whose value canopen offset by the node ID
    relative: tuple[tuple[int, int, str], ...]


_lock = threading.Lock()
_templates: dict[tuple[str, bool], _Template] = {}
#: how many times this process parsed an EDS file (what the cache saves; read by tests)
parse_count = 0
#: how many templates this process read from the disk cache (read by tests)
disk_hits = 0

#: bump when what a cache file holds changes (old files then miss and are rewritten)
DISK_FORMAT = 1
_MAGIC = b"hil-eds-template\n"
#: ``HIL_CACHE_DIR`` set to this: no disk cache
CACHE_OFF = "off"


#: the file types canopen reads with its EDS importer (the ones cached here)
EDS_SUFFIXES = (".eds", ".dcf")


def import_od(source, node_id: int | None = None) -> canopen.ObjectDictionary:
    """``canopen.import_od`` with EDS and DCF paths cached (see :func:`import_eds`); any
    other source (a file object, an EPF file or tree) goes to canopen as it is."""
    if isinstance(source, (str, Path)) and Path(source).suffix.lower() in EDS_SUFFIXES:
        return import_eds(source, node_id)
    return canopen.import_od(source, node_id)


def import_eds(path: str | Path, node_id: int | None) -> canopen.ObjectDictionary:
    """The dictionary ``canopen.import_od(path, node_id)`` returns, parsed at most once
    per file content and process; each call returns a new, independent copy."""
    text = Path(path).read_text()  # the encoding canopen's own open() uses
    digest = hashlib.sha256(text.encode()).digest()
    key = (str(Path(path).resolve()), node_id is None)
    with _lock:
        template = _templates.get(key)
        if template is None or template.digest != digest:
            template = _load_or_parse(text, path, digest, node_id is None)
            _templates[key] = template
    od = pickle.loads(template.pickled)
    if node_id is not None:
        _rebase(od, template.relative, node_id)
    return od


def cache_dir() -> Path | None:
    """Where parsed templates are kept across processes (None: ``HIL_CACHE_DIR=off``)."""
    configured = os.environ.get("HIL_CACHE_DIR")
    if configured == CACHE_OFF:
        return None
    if configured:
        return Path(configured) / "eds"
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "hil-fieldbus" / "eds"


def _disk_key(digest: bytes, without_node_id: bool) -> bytes:
    """What a template depends on besides the file: a new canopen, Python or pickle
    could parse or pickle differently, so each has templates of its own."""
    return "|".join(
        (
            f"hil-eds-template {DISK_FORMAT}",
            digest.hex(),
            "file node ID" if without_node_id else f"node {TEMPLATE_NODE_ID}",
            f"canopen {canopen.__version__}",
            f"python {sys.implementation.cache_tag} {sys.version}",
            f"pickle {pickle.HIGHEST_PROTOCOL}",
        )
    ).encode()


def _disk_path(directory: Path, key: bytes) -> Path:
    return directory / f"{hashlib.sha256(key).hexdigest()}.pickle"


def _load_or_parse(text: str, path, digest: bytes, without_node_id: bool) -> _Template:
    """The template from the disk cache if a sound file for exactly this key is there,
    else parsed (and written there)."""
    global disk_hits
    directory = cache_dir()
    if directory is None:
        return _parse(text, path, digest, without_node_id)
    key = _disk_key(digest, without_node_id)
    file = _disk_path(directory, key)
    template = _read_disk(file, key, digest)
    if template is not None:
        disk_hits += 1
        return template
    template = _parse(text, path, digest, without_node_id)
    _write_disk(file, key, template)
    return template


def _read_disk(file: Path, key: bytes, digest: bytes) -> _Template | None:
    """The template in ``file``, or None for anything but a whole, matching file."""
    try:
        blob = file.read_bytes()
    except OSError:
        return None
    head = len(_MAGIC) + 32
    if not blob.startswith(_MAGIC) or len(blob) <= head:
        return None
    payload = blob[head:]
    if hashlib.sha256(payload).digest() != blob[len(_MAGIC) : head]:
        return None  # truncated or corrupt: never unpickled
    try:
        stored_key, relative, pickled = pickle.loads(payload)
        if stored_key != key:
            return None
        relative = tuple((int(i), int(s), str(a)) for i, s, a in relative)
    except Exception:  # noqa: BLE001 - an unreadable file is a miss, whatever it holds
        return None
    if not isinstance(pickled, bytes):
        return None
    return _Template(digest, pickled, relative)


def _write_disk(file: Path, key: bytes, template: _Template) -> None:
    payload = pickle.dumps((key, template.relative, template.pickled), pickle.HIGHEST_PROTOCOL)
    try:
        file.parent.mkdir(parents=True, exist_ok=True, mode=0o700)
        fd, temporary = tempfile.mkstemp(dir=file.parent, prefix=".", suffix=".tmp")
        try:
            with os.fdopen(fd, "wb") as out:
                out.write(_MAGIC + hashlib.sha256(payload).digest() + payload)
            os.replace(temporary, file)
        except BaseException:
            os.unlink(temporary)
            raise
    except OSError:
        pass  # an unwritable cache costs the next process a parse, nothing else


def _parse(text: str, path: str | Path, digest: bytes, without_node_id: bool) -> _Template:
    global parse_count
    parse_count += 1
    source = io.StringIO(text)
    source.name = str(path)
    # without a node ID canopen takes the file's own (DeviceComissioning NodeID), if any
    od = _canopen_import_eds(source, None if without_node_id else TEMPLATE_NODE_ID)
    relative = () if without_node_id else tuple(_relative_entries(od))
    return _Template(digest, pickle.dumps(od, pickle.HIGHEST_PROTOCOL), relative)


def _variables(od: canopen.ObjectDictionary):
    for obj in od.values():
        yield from obj.values() if isinstance(obj, (ODRecord, ODArray)) else (obj,)


def _relative_entries(od: canopen.ObjectDictionary):
    """Where canopen's conversion added the node ID: an integer value whose raw text
    names $NODEID (the test canopen's ``_convert_variable`` applies)."""
    for var in _variables(od):
        for raw, attribute in (("default_raw", "default"), ("value_raw", "value")):
            text = getattr(var, raw, None)
            value = getattr(var, attribute, None)
            if (
                isinstance(text, str)
                and "$NODEID" in text.replace(" ", "").upper()
                and type(value) is int
            ):
                yield var.index, var.subindex, attribute


def _rebase(od: canopen.ObjectDictionary, relative, node_id: int) -> None:
    for index, sub, attribute in relative:
        obj = od.indices[index]
        var: ODVariable = obj if isinstance(obj, ODVariable) else obj.subindices[sub]
        setattr(var, attribute, getattr(var, attribute) + node_id - TEMPLATE_NODE_ID)
    if od.node_id is not None:  # set by a [DeviceComissioning] section
        od.node_id = node_id
