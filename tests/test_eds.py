"""The EDS files (CiA 306) of the device kinds: up to date, loadable by canopen, true to the device.

(a) the checked-in file is what ``hil.protocols.eds`` writes from the authored
dictionary (``python -m hil.protocols.eds`` regenerates it);
(b) canopen's own EDS importer reads it, and the generated text round-trips
to the authored dictionary entry by entry;
(c) the running device and the file agree: every entry of the file exists in
the device and vice versa, every readable entry uploads by SDO with the
size of its data type and its EDS default, every writable entry has a data
type and accepts its own default back.
"""

from __future__ import annotations

import configparser

import canopen
import pytest
from canopen.objectdictionary import ODArray, ODRecord, ODVariable
from canopen.sdo.exceptions import SdoAbortedError

from hil.protocols import cia301 as c
from hil.protocols.cia402 import State
from hil.protocols.eds import ARRAY, RECORD, VAR, dictionaries, eds_path, eds_text, load_od
from tests.helpers import make_cell

KINDS = sorted(dictionaries())
NODE = 4
READABLE = ("ro", "rw", "const", "rwr", "rww")
WRITABLE = ("rw", "wo", "rwr", "rww")


def entries_of(od: canopen.ObjectDictionary) -> dict[tuple[int, int], ODVariable]:
    out = {}
    for obj in od.values():
        members = obj.values() if isinstance(obj, (ODRecord, ODArray)) else [obj]
        for entry in members:
            out[(entry.index, entry.subindex)] = entry
    return out


def authored_entries(kind: str, node_id: int) -> dict[tuple[int, int], tuple]:
    """(index, sub) -> (obj kind, Entry, default as it reads for node_id)."""
    _, objects = dictionaries()[kind]
    out = {}
    for obj in objects:
        for sub, entry in obj.entries.items():
            default = entry.default
            if entry.node_relative:
                default = int(default) + node_id
            out[(obj.index, sub)] = (obj.kind, entry, default)
    return out


def is_process_value(entry: ODVariable) -> bool:
    """Read-only, PDO-mappable: a value the firmware computes (statusword, inputs, actuals)."""
    return entry.access_type == "ro" and entry.pdo_mappable


def label(key) -> str:
    return f"0x{key[0]:04X}:{key[1]}"


@pytest.fixture(scope="module")
def device_cell():
    made = make_cell((NODE,))
    yield made
    made.close()


# --- (a) up to date ----------------------------------------------------------------------------
@pytest.mark.parametrize("kind", KINDS)
def test_checked_in_eds_is_what_the_authored_dictionary_generates(kind):
    info, objects = dictionaries()[kind]
    generated = eds_text(kind, info, objects)
    checked_in = eds_path(kind).read_text()
    if generated != checked_in:
        stale = [
            f"  line {n}: file {old!r} != generated {new!r}"
            for n, (old, new) in enumerate(
                zip(checked_in.splitlines(), generated.splitlines()), start=1
            )
            if old != new
        ]
        pytest.fail(
            f"{eds_path(kind)} is stale; run `python -m hil.protocols.eds`:\n"
            + "\n".join(stale[:20])
        )


@pytest.mark.parametrize("kind", KINDS)
def test_eds_file_name_field_names_the_file(kind):
    parser = configparser.ConfigParser(strict=False)
    parser.optionxform = str
    parser.read_string(eds_path(kind).read_text())
    assert parser.get("FileInfo", "FileName") == eds_path(kind).name


# --- (b) canopen loads it ------------------------------------------------------------------------
@pytest.mark.parametrize("kind", KINDS)
def test_canopen_imports_the_checked_in_eds(kind):
    info, objects = dictionaries()[kind]
    od = canopen.import_od(str(eds_path(kind)), NODE)
    assert sorted(od.keys()) == sorted(o.index for o in objects)
    assert od.device_information.nr_of_RXPDO == info.n_rpdo
    assert od.device_information.nr_of_TXPDO == info.n_tpdo
    assert od.device_information.vendor_number == info.vendor_number
    assert od.device_information.product_number == info.product_number
    assert od.device_information.revision_number == info.revision_number
    assert set(entries_of(od)) == set(authored_entries(kind, NODE))


@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("node_id", [1, NODE, 127])
def test_generated_eds_round_trips_through_canopen_to_the_authored_dictionary(
    kind, node_id, tmp_path
):
    info, objects = dictionaries()[kind]
    path = tmp_path / f"{kind}.eds"
    path.write_text(eds_text(kind, info, objects))
    od = canopen.import_od(str(path), node_id)
    kinds = {obj.index: obj.kind for obj in objects}
    for index in od.keys():
        obj = od[index]
        expected = {VAR: ODVariable, RECORD: ODRecord, ARRAY: ODArray}[kinds[index]]
        assert isinstance(obj, expected), f"0x{index:04X}"
    imported = entries_of(od)
    authored = authored_entries(kind, node_id)
    assert set(imported) == set(authored)
    for key, (_, entry, default) in authored.items():
        got = imported[key]
        where = label(key)
        assert got.data_type == entry.data_type, where
        assert got.access_type == entry.access, where
        assert got.pdo_mappable == entry.pdo_mappable, where
        assert got.min == entry.low and got.max == entry.high, where
        if entry.data_type == c.REAL32:
            assert got.default == pytest.approx(default), where
        elif entry.data_type in (c.OCTET_STRING, c.DOMAIN):
            assert bytes(got.default or b"") == bytes(default or b""), where
        else:
            assert got.default == default, where


# --- (c) device and EDS agree ------------------------------------------------------------------
@pytest.mark.parametrize("kind", KINDS)
def test_no_writable_entry_lacks_a_data_type(kind):
    parser = configparser.ConfigParser(strict=False)
    parser.optionxform = str
    parser.read_string(eds_path(kind).read_text())
    known = set(c.STRUCT_CODES) | set(c.VARIABLE_SIZE_TYPES)
    checked = 0
    for section in parser.sections():
        if not parser.has_option(section, "AccessType"):
            continue
        if parser.get(section, "AccessType").lower() in WRITABLE:
            checked += 1
            assert parser.has_option(section, "DataType"), f"[{section}] has no DataType"
            assert int(parser.get(section, "DataType"), 0) in known, f"[{section}]"
    assert checked > 0


def test_every_eds_entry_is_in_the_device_store_and_vice_versa(device_cell):
    eds = entries_of(load_od("stepper_card", NODE))
    store = device_cell.card.store
    assert set(store.entries) == set(eds)
    authored = authored_entries("stepper_card", NODE)
    assert set(store.entries) == set(authored), "the device holds the authored dictionary"
    for key, entry in store.entries.items():
        assert entry.data_type == eds[key].data_type, label(key)
        assert entry.access_type == eds[key].access_type, label(key)


def test_every_readable_entry_uploads_its_eds_default_with_its_type_size(device_cell):
    """Parameters upload their EDS default; process values (ro, mappable) their live value."""
    node = device_cell.node
    problems = []
    checked = 0
    for key, entry in entries_of(load_od("stepper_card", NODE)).items():
        if entry.access_type not in READABLE:
            continue
        try:
            raw = node.sdo.upload(*key)
        except SdoAbortedError as err:
            problems.append(f"{label(key)}: upload aborted 0x{err.code:08X}")
            continue
        checked += 1
        size = c.type_size(entry.data_type)
        if size is not None and len(raw) != size:
            problems.append(f"{label(key)}: {len(raw)} bytes, type needs {size}")
            continue
        value = entry.decode_raw(raw)
        if key == (0x1018, 4):
            expected = device_cell.card.serial_number  # "set per node" (EDS description)
        elif is_process_value(entry):
            if entry.name == "Statusword":
                State.from_statusword(value)  # a valid CiA 402 state, whatever it is
            continue
        else:
            expected = entry.default
        if entry.data_type == c.VISIBLE_STRING and len(raw) != len(str(expected).encode()):
            problems.append(f"{label(key)}: {len(raw)} bytes for {expected!r}")
        if value != expected:
            problems.append(f"{label(key)} {entry.name}: device {value!r}, EDS {expected!r}")
    assert checked > 250
    assert problems == []


def test_every_writable_parameter_accepts_its_eds_default_back():
    made = make_cell((NODE,))
    try:
        node, store = made.node, made.card.store
        refused = {}
        for key, entry in entries_of(load_od("stepper_card", NODE)).items():
            if entry.access_type not in WRITABLE:
                continue
            if (
                0x1600 <= key[0] < 0x1800
                or 0x1A00 <= key[0] < 0x1C00
                or (0x1800 <= key[0] < 0x1A00 and key[1] in (3, 6))
            ):
                continue  # PDO mapping, inhibit time, SYNC start: only while the PDO is invalid
            if 0x1381 <= key[0] <= 0x13C0 and key[1] > 0:
                continue  # SRDO mapping entries: only while the mapped count is 0
            try:
                node.sdo.download(*key, entry.encode_raw(entry.default))
            except SdoAbortedError as err:
                refused[key] = err.code
                continue
            assert store.get(*key) == entry.default, label(key)
        assert {label(k): hex(v) for k, v in refused.items()} == {}
        assert made.side.dispatcher.handler_errors == []
    finally:
        made.close()


@pytest.mark.parametrize("kind", KINDS)
def test_eds_defaults_lie_within_their_limits(kind):
    for key, entry in entries_of(canopen.import_od(str(eds_path(kind)), NODE)).items():
        if entry.default is None or isinstance(entry.default, (str, bytes)):
            continue
        if entry.min is not None:
            assert entry.default >= entry.min, label(key)
        if entry.max is not None:
            assert entry.default <= entry.max, label(key)
        low, high = c.INTEGER_RANGES.get(entry.data_type, (None, None))
        if low is not None:
            assert low <= entry.default <= high, f"{label(key)} outside its data type"


@pytest.mark.parametrize("kind", KINDS)
def test_default_pdo_mappings_name_mappable_objects_of_their_size_within_64_bits(kind):
    od = canopen.import_od(str(eds_path(kind)), NODE)
    entries = entries_of(od)
    checked = 0
    for map_index in [i for i in od.keys() if 0x1600 <= i < 0x1800 or 0x1A00 <= i < 0x1C00]:
        transmit = map_index >= 0x1A00
        count = entries[(map_index, 0)].default
        bits = 0
        for sub in range(1, count + 1):
            word = entries[(map_index, sub)].default
            key, length = (word >> 16, (word >> 8) & 0xFF), word & 0xFF
            mapped = entries.get(key)
            assert mapped is not None, f"0x{map_index:04X}:{sub} maps missing {label(key)}"
            assert mapped.pdo_mappable, f"0x{map_index:04X}:{sub} maps {label(key)}"
            assert c.type_size(mapped.data_type) * 8 == length, f"0x{map_index:04X}:{sub}"
            assert mapped.access_type != ("wo" if transmit else "ro"), f"0x{map_index:04X}"
            bits += length
            checked += 1
        assert bits <= 64, f"0x{map_index:04X}: {bits} bits"
    assert checked > 0
