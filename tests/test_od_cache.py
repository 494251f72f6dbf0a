"""EDS files parsed once per process (hil.protocols.od_cache): same dictionaries, own copies.

(a) what the cache hands out is, attribute by attribute, what a fresh
``canopen.import_od`` builds, for every device kind and node ID (``$NODEID``
defaults included) and for a DCF with its own node ID;
(b) every call gets an independent dictionary: changing one changes neither another
node's nor what later callers get;
(c) the cache is used: one parse per file, however many devices, drivers and
decoders ask, and a changed file is parsed again;
(d) the disk cache across processes: a dictionary loaded from it is canopen's parse for
every shipped EDS and node ID; a corrupt, truncated, stale or foreign file, or an
unwritable directory, costs a parse and nothing else.
"""

from __future__ import annotations

import os
import subprocess
import sys

import canopen
import pytest
from canopen.objectdictionary import ODArray, ODRecord, ODVariable, ObjectDictionary

from hil.protocols import od_cache
from hil.protocols.eds import dictionaries, eds_path, load_od
from tests.helpers import make_cell

KINDS = sorted(dictionaries())


def state(x):
    """Everything a dictionary holds, as plain nested tuples (parents by index)."""
    if isinstance(x, (ODVariable, ODRecord, ODArray, ObjectDictionary)) or (
        type(x).__name__ == "DeviceInformation"
    ):
        out = [type(x).__name__]
        for name, value in vars(x).items():
            if name == "parent":
                out.append((name, type(value).__name__, getattr(value, "index", None)))
            else:
                out.append((name, state(value)))
        return tuple(out)
    if isinstance(x, dict):
        return ("dict",) + tuple((state(k), state(v)) for k, v in x.items())
    if isinstance(x, (list, tuple)):
        return (type(x).__name__,) + tuple(state(v) for v in x)
    if isinstance(x, (set, frozenset)):
        return ("set",) + tuple(sorted(map(repr, x)))
    assert isinstance(x, (int, float, str, bytes, type(None))), type(x)
    return (type(x).__name__, repr(x))


@pytest.fixture
def empty_cache(monkeypatch, tmp_path):
    """A cache of its own for the test (nothing parsed yet, count from 0; an empty disk
    cache in the test's directory)."""
    monkeypatch.setattr(od_cache, "_templates", {})
    monkeypatch.setattr(od_cache, "parse_count", 0)
    monkeypatch.setattr(od_cache, "disk_hits", 0)
    monkeypatch.setenv("HIL_CACHE_DIR", str(tmp_path / "cache"))


def forget_memory(monkeypatch):
    """As a new process: nothing parsed in memory (the disk cache stays)."""
    monkeypatch.setattr(od_cache, "_templates", {})


@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("node_id", [None, 1, 4, 5, 127])
def test_same_dictionary_as_a_fresh_canopen_parse(kind, node_id):
    fresh = canopen.import_od(str(eds_path(kind)), node_id)
    assert state(load_od(kind, node_id)) == state(fresh)


def test_node_relative_defaults_follow_the_node_id(empty_cache):
    tpdo1_cob_id = {n: load_od("stepper_card", n)[0x1800][1].default for n in (4, 5, 127)}
    assert {n: cob & 0x7FF for n, cob in tpdo1_cob_id.items()} == {
        4: 0x184,
        5: 0x185,
        127: 0x1FF,
    }
    assert load_od("stepper_card", 4)[0x1014].default & 0x7FF == 0x84  # EMCY
    assert od_cache.parse_count == 1


DCF = """[FileInfo]
FileName=cached.dcf
[DeviceInfo]
VendorName=test
NrOfRXPDO=0
NrOfTXPDO=1
[DeviceComissioning]
NodeID=0x22
Baudrate=500
[MandatoryObjects]
SupportedObjects=2
1=0x1000
2=0x1014
[1000]
ParameterName=Device type
DataType=0x0007
AccessType=ro
DefaultValue=0x191
[1014]
ParameterName=COB-ID EMCY
DataType=0x0007
AccessType=rw
DefaultValue=$NODEID+0x80
ParameterValue=$NODEID + 0x80
"""


@pytest.mark.parametrize("node_id", [None, 5])
def test_a_dcf_with_its_own_node_id(tmp_path, empty_cache, node_id):
    path = tmp_path / "cached.dcf"
    path.write_text(DCF)
    fresh = canopen.import_od(str(path), node_id)
    cached = od_cache.import_od(str(path), node_id)
    assert state(cached) == state(fresh)
    assert cached.node_id == (0x22 if node_id is None else node_id)
    assert cached[0x1014].default == cached[0x1014].value == 0x80 + cached.node_id


def test_every_call_gets_a_dictionary_of_its_own(empty_cache):
    first, second = load_od("stepper_card", 4), load_od("stepper_card", 4)
    untouched = state(second)
    assert first is not second
    first[0x1800][1].default = 0x80000184
    first[0x1018][1].value_descriptions[1] = "changed"
    del first[0x1017]
    first.add_object(ODVariable("added", 0x2F00))
    first.device_information.vendor_name = "changed"
    first.device_information.allowed_baudrates.add(1)
    assert state(second) == untouched
    assert state(load_od("stepper_card", 4)) == untouched
    assert od_cache.parse_count == 1


def test_the_cache_parses_each_file_once(empty_cache):
    for node_id in (4, 5, 6, 4):
        load_od("stepper_card", node_id)
    load_od("bldc_drive", 2)
    assert od_cache.parse_count == 2
    load_od("stepper_card", None)  # the file's own node ID, if any: a template of its own
    assert od_cache.parse_count == 3


def test_a_changed_file_is_parsed_again(tmp_path, empty_cache):
    path = tmp_path / "card.eds"
    text = eds_path("stepper_card").read_text()
    path.write_text(text)
    assert (
        od_cache.import_eds(path, 4)[0x1000].default == load_od("stepper_card", 4)[0x1000].default
    )
    path.write_text(
        text.replace("[1000]\n", "[1000]\n;edited\n").replace(
            "ParameterName=Device type", "ParameterName=Edited"
        )
    )
    assert od_cache.import_eds(path, 4)[0x1000].name == "Edited"
    # the copy, the original (same content: the copy's template, from disk), the edited copy
    assert (od_cache.parse_count, od_cache.disk_hits) == (2, 1)


def test_devices_and_host_nodes_share_one_parse_but_no_dictionary(empty_cache):
    cell = make_cell((4, 5, 6))
    try:
        dictionaries = [d.store.od for d in cell.cards.values()] + [
            node.object_dictionary for node in cell.nodes.values()
        ]
        assert len({id(od) for od in dictionaries}) == 6
        assert od_cache.parse_count == 1
    finally:
        cell.close()


def test_other_sources_go_to_canopen(tmp_path, empty_cache):
    path = tmp_path / "card.eds"
    path.write_text(eds_path("stepper_card").read_text())
    with open(path) as source:
        od = od_cache.import_od(source, 4)
    assert state(od) == state(load_od("stepper_card", 4))
    assert od_cache.parse_count == 1  # load_od's; the file object was canopen's own parse


# --- (d) the disk cache -------------------------------------------------------------------


@pytest.mark.parametrize("kind", KINDS)
def test_the_disk_cache_gives_canopens_dictionary(kind, empty_cache, monkeypatch):
    for node_id in (None, 1, 4, 127):
        load_od(kind, node_id)  # parsed and written
    assert (od_cache.parse_count, od_cache.disk_hits) == (2, 0)
    forget_memory(monkeypatch)
    for node_id in (None, 1, 4, 5, 127):
        fresh = canopen.import_od(str(eds_path(kind)), node_id)
        assert state(load_od(kind, node_id)) == state(fresh)
    assert (od_cache.parse_count, od_cache.disk_hits) == (2, 2)  # both templates from disk


def _cache_files():
    return sorted(od_cache.cache_dir().glob("*.pickle"))


@pytest.mark.parametrize(
    "damage",
    [
        lambda blob: blob[: len(blob) // 2],  # truncated
        lambda blob: blob[:-1] + bytes([blob[-1] ^ 1]),  # one bit of the payload
        lambda blob: b"",
        lambda blob: b"not a cache file at all",
        lambda blob: blob.replace(od_cache._MAGIC, b"x" * len(od_cache._MAGIC)),
    ],
    ids=["truncated", "bit-flip", "empty", "garbage", "bad-magic"],
)
def test_a_damaged_cache_file_is_parsed_again_and_rewritten(empty_cache, monkeypatch, damage):
    load_od("stepper_card", 4)
    [file] = _cache_files()
    good = file.read_bytes()
    file.write_bytes(damage(good))
    forget_memory(monkeypatch)
    assert state(load_od("stepper_card", 4)) == state(
        canopen.import_od(str(eds_path("stepper_card")), 4)
    )
    assert (od_cache.parse_count, od_cache.disk_hits) == (2, 0)
    assert file.read_bytes() == good  # written again, whole


def test_a_cache_file_for_another_key_is_not_used(empty_cache, monkeypatch):
    """A sound file whose key is not this one's (another canopen, file or format that
    happens to sit under this name) is a miss."""
    load_od("stepper_card", 4)
    load_od("bldc_drive", 4)
    stepper, bldc = (
        od_cache._disk_path(
            od_cache.cache_dir(),
            od_cache._disk_key(
                __import__("hashlib").sha256(eds_path(k).read_text().encode()).digest(), False
            ),
        )
        for k in ("stepper_card", "bldc_drive")
    )
    stepper.write_bytes(bldc.read_bytes())  # the BLDC template under the stepper's name
    forget_memory(monkeypatch)
    assert (
        load_od("stepper_card", 4)[0x1000].default
        == canopen.import_od(str(eds_path("stepper_card")), 4)[0x1000].default
    )
    assert od_cache.parse_count == 3


def test_the_key_names_canopen_python_and_the_file(monkeypatch):
    digest = bytes(32)
    key = od_cache._disk_key(digest, False)
    assert canopen.__version__.encode() in key and digest.hex().encode() in key
    assert sys.version.encode() in key
    assert od_cache._disk_key(digest, True) != key
    monkeypatch.setattr(od_cache, "DISK_FORMAT", od_cache.DISK_FORMAT + 1)
    assert od_cache._disk_key(digest, False) != key
    monkeypatch.setattr(canopen, "__version__", "0.0.0")
    assert od_cache._disk_key(digest, False) != key


def test_a_changed_eds_misses_the_disk_cache(tmp_path, empty_cache, monkeypatch):
    path = tmp_path / "card.eds"
    text = eds_path("stepper_card").read_text()
    path.write_text(text)
    od_cache.import_eds(path, 4)
    path.write_text(text.replace("ParameterName=Device type", "ParameterName=Edited"))
    forget_memory(monkeypatch)
    assert od_cache.import_eds(path, 4)[0x1000].name == "Edited"
    assert (od_cache.parse_count, od_cache.disk_hits) == (2, 0)
    assert len(_cache_files()) == 2  # one template per content


def test_an_unwritable_cache_only_costs_the_parse(tmp_path, empty_cache, monkeypatch):
    blocked = tmp_path / "a-file"
    blocked.write_text("")  # the cache directory would be below a file: mkdir fails
    monkeypatch.setenv("HIL_CACHE_DIR", str(blocked))
    assert state(load_od("pd3_daq", 9)) == state(canopen.import_od(str(eds_path("pd3_daq")), 9))
    forget_memory(monkeypatch)
    load_od("pd3_daq", 9)
    assert (od_cache.parse_count, od_cache.disk_hits) == (2, 0)


def test_the_disk_cache_can_be_turned_off(empty_cache, monkeypatch):
    monkeypatch.setenv("HIL_CACHE_DIR", od_cache.CACHE_OFF)
    assert od_cache.cache_dir() is None
    load_od("robot_axes", 3)
    forget_memory(monkeypatch)
    load_od("robot_axes", 3)
    assert (od_cache.parse_count, od_cache.disk_hits) == (2, 0)


def test_a_new_process_reads_the_templates_another_wrote(tmp_path):
    """Across processes, as ``hil up`` uses it: the second process parses nothing."""
    env = dict(os.environ, HIL_CACHE_DIR=str(tmp_path))
    code = (
        "from hil.protocols import od_cache; from hil.protocols.eds import load_od; "
        "[load_od(k, 5) for k in ('stepper_card', 'safety_plc')]; "
        "print(od_cache.parse_count, od_cache.disk_hits)"
    )
    runs = [
        subprocess.run(
            [sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True
        ).stdout.split()
        for _ in range(2)
    ]
    assert runs == [["2", "0"], ["0", "2"]]
