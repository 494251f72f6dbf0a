"""Virtual PD3 sensor-array DAQ: a CiA 404 measuring device with 9 analogue input channels.

The DAQ of the fault-tolerant force/torque source: bridge amplifiers and a
16-bit ADC for the nine channels of three Nitta PD3 3-axis force sensors.
Objects, scaling and units: ``hil.protocols.pd3_daq_od`` (the EDS says the
same).

The bridges' output voltages come from the world (``analog_input``: the
sensors of ``devices.plants.pd3_sensor`` on the end-effector plant); without
a world every channel reads 0 mV. The ADC samples all channels on the
device clock's grid of the sample rate 0x6114 (absolute multiples of it, so
stepped runs are exact), and each sample updates FV, PV and status; a SYNC's
TPDOs carry the last sample at or before it. What a real DAQ can see of a
sensor fault is all the bus sees: the values, a not-valid status and EMCY
0x5000 for an open circuit (no excitation current), overload bits at the
ADC's rails. A peeled gauge, a stuck or offset reading look like forces.
"""

from __future__ import annotations

import math
from typing import Callable

import numpy as np

from devices.canopen.node import CanopenDevice
from hil.clock import DeviceClock
from hil.protocols import pd3_daq_od as od
from hil.protocols.cia301 import ErrorRegisterBit, SdoAbort, SdoAbortError

N = od.N_CHANNELS
REAL32_MAX = 3.4028234663852886e38  # the largest finite IEEE 754 single
CODE_MIN, CODE_MAX = -(1 << (od.ADC_BITS - 1)), (1 << (od.ADC_BITS - 1)) - 1

#: the world's bridge outputs at a time: (mV per channel, open circuit per channel), as
#: lists of floats and bools (what the per-sample code takes as it is; arrays are converted)
AnalogInput = Callable[[float], tuple[list[float], list[bool]]]


def _real32(value: float) -> float:
    """A result as the firmware's float32 arithmetic has it: beyond the REAL32 range, +-inf
    (IEEE 754 overflow; the 16-bit PV saturates), never a value REAL32 cannot carry."""
    return math.copysign(math.inf, value) if abs(value) > REAL32_MAX else value


def _per_channel(index: int) -> tuple[tuple[int, int], ...]:
    return tuple((index, n) for n in range(1, N + 1))


#: the registers one sample writes, per channel 1..9 (``Pd3Daq._sample``)
_STATUS_KEYS = _per_channel(od.AI_STATUS)
_FV_KEYS = _per_channel(od.AI_INPUT_FV)
_FV16_KEYS = _per_channel(od.AI_INPUT_FV_INT16)
_PV_VALUE_KEYS = _per_channel(od.AI_INPUT_PV)
_PV16_KEYS = _per_channel(od.AI_INPUT_PV_INT16)
_SAMPLE_KEYS = _FV_KEYS + _FV16_KEYS + _PV_VALUE_KEYS + _PV16_KEYS  # a sample's values, in order
#: per channel 1..9 the keys of its process value's scaling (``Pd3Daq._set_process_value``)
_PV_KEYS = tuple(
    tuple(
        (index, n)
        for index in (
            od.AI_SCALING_1_FV,
            od.AI_SCALING_1_PV,
            od.AI_SCALING_2_FV,
            od.AI_SCALING_2_PV,
            od.AI_INPUT_OFFSET,
            od.AI_INPUT_PV,
            od.AI_INPUT_PV_INT16,
            od.AI_DECIMAL_DIGITS_PV,
        )
    )
    for n in range(1, N + 1)
)


class Pd3Daq(CanopenDevice):
    kind = "pd3_daq"
    protocol = "CANopen CiA 404 (analogue input, 9 channels)"
    DEFAULT_NODE_IDS = (16,)

    PARAMS: dict = {}  # no cell parameters: the sensors are the world's

    def __init__(self, node_id: int, clock: DeviceClock, *, serial_number: int | None = None):
        super().__init__(node_id, clock, serial_number)
        key = self.store.key  # the dictionary's own key objects: lookups match by identity
        self._sample_keys = tuple(key(*k) for k in _SAMPLE_KEYS)
        self._status_keys = tuple(key(*k) for k in _STATUS_KEYS)
        self._summary_key = key(od.AI_STATUS_SUMMARY, 0)
        self.analog_input: AnalogInput | None = None
        #: the world's live sensor-fault hook: (fault, channel 1..9, params) -> None
        self.sensor_faults: Callable[[str, int, dict], None] | None = None
        self._sampled_us = clock.now_us
        self.firmware_reset()
        self._install_profile_rules()

    def firmware_reset(self) -> None:
        #: per channel at the last sample: no excitation current; the ADC code
        self.open_circuit: list[bool] = [False] * N
        self.codes: list[int] = [0] * N
        self._reported_open = [False] * N
        self._reported_any = False  # any(_reported_open)
        self._registers_changed()
        self._sample(self.clock.now_us, publish_emcy=False)

    # --- sampling ------------------------------------------------------------------------
    def firmware_due_us(self, now_us: int) -> int | None:
        """Real time: without a world every channel reads 0 mV, so once sampled (the tick
        after any frame re-samples: a new scaling or operating mode applies) no register
        can change; nothing is due. With a world the ADC samples on every tick, in any NMT
        state (a host may read FV and PV by SDO in pre-operational)."""
        return now_us if self.analog_input is not None else None

    def step(self, now_us: int) -> None:
        rate = self.store.get(od.AI_ADC_SAMPLE_RATE, 0)
        due = (self._sampled_us // rate + 1) * rate
        if due > now_us:
            return
        last = now_us // rate * rate  # only the latest sample matters for the registers,
        if last - due > 4 * rate:  # but a long real-time gap is not replayed sample by sample
            due = last
        for t in range(due, last + 1, rate):
            self._sample(t)
        self._sampled_us = last

    def _sample(self, t_us: int, publish_emcy: bool = True) -> None:
        """One ADC sample of all channels: codes, then per channel status, FV and PV.

        Per sample (every ms with a world), so this is the fast form in plain floats: the
        channels' scaling constants are read from the dictionary once
        (:meth:`_channel_constants`), and while every channel is on and no code at a rail
        (every status 0 or, open circuit, not valid) each register is one list and one
        ``dict.update``; otherwise :meth:`_sample_channels` goes channel by channel. EMCY
        only when the set of open channels changed; a NaN voltage (no real bridge gives
        one) reads code 0. :class:`ReferencePd3Daq` keeps the per-channel form of before;
        all write the same values, bit for bit (``tests/test_ft_fast_vs_reference.py``)."""
        millivolts, open_circuit = self._inputs(t_us)
        if self._constants is None:
            self._channel_constants()
        lsb = od.ADC_LSB_MV
        try:
            codes = [round(mv / lsb) for mv in millivolts]  # rint: round half to even
        except (ValueError, OverflowError):  # NaN or inf
            codes = None
        if codes is None or not self._all_on or min(codes) <= CODE_MIN or max(codes) >= CODE_MAX:
            self._sample_channels(millivolts, open_circuit, publish_emcy)
            return
        field_mv = [code * lsb for code in codes]
        low_fv, low_pv, d_pv, d_fv, offset, scale = self._scaling
        pv = [  # _set_process_value's two-point scaling, in its order
            lp + (f - lf) * dp / df - o
            for f, lf, lp, dp, df, o in zip(field_mv, low_fv, low_pv, d_pv, d_fv, offset)
        ]
        if not (max(pv) <= REAL32_MAX and min(pv) >= -REAL32_MAX):  # (a NaN first: here too)
            pv = [_real32(v) for v in pv]
        scaled = [v * sc for v, sc in zip(pv, scale)]
        pv16 = [
            -32768 if v <= -32768 else 32767 if v >= 32767 else round(v) if v == v else 0
            for v in scaled
        ]
        self.codes = codes
        self.open_circuit = open_circuit
        values = self.store.values
        values.update(zip(self._sample_keys, field_mv + codes + pv + pv16))
        if True in open_circuit:  # those not valid, the others 0
            not_valid = od.STATUS_NOT_VALID
            values.update(zip(self._status_keys, [not_valid if o else 0 for o in open_circuit]))
            summary = 0
            for n, open_n in enumerate(open_circuit):
                if open_n:
                    summary |= 1 << n
            values[self._summary_key] = summary
            self._statuses_clear = False
        elif not self._statuses_clear:  # every status 0 (ro: only this firmware writes them)
            values.update(zip(self._status_keys, [0] * N))
            values[self._summary_key] = 0
            self._statuses_clear = True
        if publish_emcy and open_circuit != self._reported_open:
            self._report_open_circuits()

    def _sample_channels(self, millivolts, open_circuit, publish_emcy: bool) -> None:
        """:meth:`_sample` channel by channel: a channel off (FV and PV held, not valid),
        open circuit (not valid) or at an ADC rail (overload)."""
        constants = self._constants
        lsb = od.ADC_LSB_MV
        not_valid, positive, negative = (
            od.STATUS_NOT_VALID,
            od.STATUS_POSITIVE_OVERLOAD,
            od.STATUS_NEGATIVE_OVERLOAD,
        )
        values = self.store.values
        codes, statuses = [], []
        summary = 0
        for n, (mv, open_n, constant) in enumerate(zip(millivolts, open_circuit, constants)):
            on, low_fv, low_pv, d_pv, d_fv, offset, scale = constant
            x = mv / lsb  # the code: rint (round half to even), then the ADC's range
            if x >= CODE_MAX:
                code = CODE_MAX
            elif x <= CODE_MIN:
                code = CODE_MIN
            else:
                code = round(x) if x == x else 0
            status = positive if code == CODE_MAX else negative if code == CODE_MIN else 0
            if status:
                summary |= 1 << (16 + n)
            if open_n or not on:
                status |= not_valid
                summary |= 1 << n
            codes.append(code)
            statuses.append(status)
            if not on:
                continue
            field_mv = code * lsb
            pv = _real32(low_pv + (field_mv - low_fv) * d_pv / d_fv - offset)
            scaled = pv * scale
            values[_FV_KEYS[n]] = field_mv
            values[_FV16_KEYS[n]] = code
            values[_PV_VALUE_KEYS[n]] = pv
            values[_PV16_KEYS[n]] = (
                -32768
                if scaled <= -32768
                else 32767
                if scaled >= 32767
                else round(scaled)
                if scaled == scaled
                else 0
            )
        self.codes = codes
        self.open_circuit = open_circuit
        values.update(zip(self._status_keys, statuses))
        values[self._summary_key] = summary
        self._statuses_clear = summary == 0
        if publish_emcy and open_circuit != self._reported_open:
            self._report_open_circuits()

    def _inputs(self, t_us: int) -> tuple[list[float], list[bool]]:
        """The world's bridge outputs at ``t_us`` as plain lists (0 mV without a world)."""
        if self.analog_input is None:
            return [0.0] * N, [False] * N
        millivolts, open_circuit = self.analog_input(t_us * 1e-6)
        if type(millivolts) is not list:
            millivolts = np.asarray(millivolts, dtype=float).tolist()
        if type(open_circuit) is not list:
            open_circuit = np.asarray(open_circuit, dtype=bool).tolist()
        return millivolts, open_circuit

    def _channel_constants(self) -> list[tuple]:
        """Per channel what a sample's scaling needs, read from the dictionary once and kept
        until one of its entries is written (:meth:`_registers_changed`): operating mode on,
        scaling 1 FV and PV, PV2 - PV1, FV2 - FV1, offset, 10^decimal digits."""
        values = self.store.values
        constants = []
        for fv1, pv1, fv2, pv2, offset, _pv, _pv16, digits in _PV_KEYS:
            low_fv, low_pv = values[fv1], values[pv1]
            constants.append(
                (
                    values[(od.AI_OPERATING_MODE, fv1[1])] == 1,
                    low_fv,
                    low_pv,
                    values[pv2] - low_pv,
                    values[fv2] - low_fv,
                    values[offset],
                    10 ** values[digits],
                )
            )
        self._all_on = all(c[0] for c in constants)
        self._scaling = [list(column) for column in zip(*constants)][1:]
        self._constants = constants
        return constants

    def _registers_changed(self, _value=None) -> None:
        """A scaling entry, the offset, the decimal digits or an operating mode was written
        (or the dictionary was reset): the next sample reads the channels' constants again
        and writes every status."""
        self._constants = None
        self._statuses_clear = False

    def _set_process_value(self, n: int, field_mv: float) -> None:
        """PV (REAL32, N) and its 16-bit form (N × 10^decimal digits, saturated): the CiA
        404 two-point scaling (:meth:`_scaled`, written out with the channel's keys)."""
        values = self.store.values
        fv1, pv1, fv2, pv2, offset, pv_key, pv16, digits = _PV_KEYS[n - 1]
        low_fv, low_pv = values[fv1], values[pv1]
        scaled_pv = low_pv + (field_mv - low_fv) * (values[pv2] - low_pv) / (values[fv2] - low_fv)
        pv = _real32(scaled_pv - values[offset])
        values[pv_key] = pv
        scaled = pv * 10 ** values[digits]
        values[pv16] = (
            -32768
            if scaled <= -32768
            else 32767
            if scaled >= 32767
            else round(scaled)
            if scaled == scaled
            else 0
        )

    def _scaled(self, n: int, field_mv: float) -> float:
        """CiA 404 two-point scaling of a field value to the process value (N)."""
        values = self.store.values
        fv1, pv1 = values[(od.AI_SCALING_1_FV, n)], values[(od.AI_SCALING_1_PV, n)]
        fv2, pv2 = values[(od.AI_SCALING_2_FV, n)], values[(od.AI_SCALING_2_PV, n)]
        return pv1 + (field_mv - fv1) * (pv2 - pv1) / (fv2 - fv1)

    def _report_open_circuits(self) -> None:
        for index, (now, before) in enumerate(zip(self.open_circuit, self._reported_open)):
            if now and not before:
                self.emcy(
                    od.EMCY_OPEN_CIRCUIT, ErrorRegisterBit.MANUFACTURER, bytes((index + 1, 1))
                )
        any_open = any(self.open_circuit)
        if self._reported_any and not any_open:
            self.emcy_reset()
        self._reported_open = list(self.open_circuit)
        self._reported_any = any_open

    def inject(self, fault: str, channel: int = 0, **params) -> None:
        """Live fault on a sensor channel (``clear`` ends it): the sensors are the world's,
        so the request goes to the world; the DAQ then sees what it would see."""
        if self.sensor_faults is None:
            raise ValueError(f"{self.kind} node {self.node_id}: no sensors attached (no F/T world)")
        if not 1 <= int(channel) <= N:
            raise ValueError(f"channel {channel} outside 1..{N}")
        self.sensor_faults(fault, int(channel), params)

    def world_state(self) -> dict[str, float]:
        return {f"ch{n}.pv_n": self.store.get(od.AI_INPUT_PV, n) for n in range(1, N + 1)}

    # --- dictionary rules ---------------------------------------------------------------------
    def _install_profile_rules(self) -> None:
        store = self.store

        def autozero(n: int):
            def check(value: int) -> None:
                if value != od.AUTOZERO_SIGNATURE:
                    raise SdoAbortError(
                        SdoAbort.CANNOT_STORE,
                        f"autozero needs the signature 0x{od.AUTOZERO_SIGNATURE:08X}",
                    )

            def act(value: int) -> None:
                field_mv = store.get(od.AI_INPUT_FV, n)
                store.set(od.AI_INPUT_OFFSET, n, _real32(self._scaled(n, field_mv)))
                self._sample_registers_again()

            return check, act

        def scaling_rule(n: int, index: int):
            def check(value: float) -> None:
                if not math.isfinite(value):
                    raise SdoAbortError(SdoAbort.INVALID_VALUE, f"{value} is not finite")
                fv1 = store.get(od.AI_SCALING_1_FV, n)
                fv2 = store.get(od.AI_SCALING_2_FV, n)
                other = fv2 if index == od.AI_SCALING_1_FV else fv1
                if index in (od.AI_SCALING_1_FV, od.AI_SCALING_2_FV) and value == other:
                    raise SdoAbortError(
                        SdoAbort.INVALID_VALUE, "scaling 1 FV and scaling 2 FV must differ"
                    )

            return check

        for n in range(1, N + 1):
            check, act = autozero(n)
            store.validate(od.AI_AUTOZERO, n, check)
            store.on_write(od.AI_AUTOZERO, n, act)
            for index in (
                od.AI_SCALING_1_FV,
                od.AI_SCALING_2_FV,
                od.AI_SCALING_1_PV,
                od.AI_SCALING_2_PV,
                od.AI_INPUT_OFFSET,
            ):
                store.validate(index, n, scaling_rule(n, index))
                store.on_write(index, n, lambda v: self._sample_registers_again())
            store.on_write(od.AI_DECIMAL_DIGITS_PV, n, lambda v: self._sample_registers_again())
            store.on_write(od.AI_OPERATING_MODE, n, self._registers_changed)
        store.on_write(od.AI_ADC_SAMPLE_RATE, 0, self._on_rate)

    def _on_rate(self, rate_us: int) -> None:
        self._sampled_us = self.clock.now_us // rate_us * rate_us

    def _sample_registers_again(self) -> None:
        """A scaling change acts on the registers at once (from the last codes, no new sample)."""
        self._registers_changed()
        for n in range(1, N + 1):
            if self.store.get(od.AI_OPERATING_MODE, n) != 1:
                continue
            self._set_process_value(n, int(self.codes[n - 1]) * od.ADC_LSB_MV)


class ReferencePd3Daq(Pd3Daq):
    """The DAQ with the per-channel sample (numpy codes, :meth:`_set_process_value` per
    channel): the reference :class:`Pd3Daq`'s fast sample is compared with, bit for bit
    (``tests/test_ft_fast_vs_reference.py``)."""

    def _sample(self, t_us: int, publish_emcy: bool = True) -> None:
        if self.analog_input is not None:
            millivolts, open_circuit = self.analog_input(t_us * 1e-6)
        else:
            millivolts, open_circuit = np.zeros(N), np.zeros(N, dtype=bool)
        rounded = np.rint(np.asarray(millivolts, dtype=float) / od.ADC_LSB_MV)
        np.maximum(rounded, CODE_MIN, out=rounded)
        np.minimum(rounded, CODE_MAX, out=rounded)
        codes = rounded.astype(int).tolist()
        open_list = np.asarray(open_circuit, dtype=bool).tolist()
        self.codes, self.open_circuit = codes, open_list
        store = self.store
        summary = 0
        for n, code, open_n in zip(range(1, N + 1), codes, open_list):
            on = store.get(od.AI_OPERATING_MODE, n) == 1
            status = od.STATUS_NOT_VALID if open_n or not on else 0
            if code >= CODE_MAX:
                status |= od.STATUS_POSITIVE_OVERLOAD
            elif code <= CODE_MIN:
                status |= od.STATUS_NEGATIVE_OVERLOAD
            store.set(od.AI_STATUS, n, status)
            if status & od.STATUS_NOT_VALID:
                summary |= 1 << (n - 1)
            if status & (od.STATUS_POSITIVE_OVERLOAD | od.STATUS_NEGATIVE_OVERLOAD):
                summary |= 1 << (15 + n)
            if not on:
                continue
            field_mv = code * od.ADC_LSB_MV
            store.set(od.AI_INPUT_FV, n, field_mv)
            store.set(od.AI_INPUT_FV_INT16, n, code)
            self._set_process_value(n, field_mv)
        store.set(od.AI_STATUS_SUMMARY, 0, summary)
        if publish_emcy:
            self._report_open_circuits()
