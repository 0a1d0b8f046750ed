"""Physics steps taken from compiled code: a controller's kernel can fly a whole tick's
physics steps (its loops, the rotors, `mj_step`) in one call instead of three Python calls
a step.

At 250 Hz the Python side of a step (numba dispatching the controller's and the rotors'
kernels, the loop, the binding's call into MuJoCo) costs about 3 us at 14 drones, a quarter
of what MuJoCo itself takes. A kernel that calls MuJoCo's C `mj_step` directly pays it once
a tick. The flight is bit-identical: the same kernels run in the same order on the same
arrays (tested against the Python loop).

`PhysicsStepper(world)` holds what such a kernel needs: the rotor bank's arrays, the
addresses of `mj_step`, the model, the data and the data's contact count. The kernel calls
`physics_ready` before each step (False: the air needs its next block of noise, drawn in
Python, so the kernel returns) and `physics_step` to step; a step that leaves contacts ends
the call too, so the caller can read them. Where the contact count cannot be located in
this MuJoCo's `mjData` (`ncon_offset` is None), `PhysicsStepper.available` is False and the
simulation flies its Python loop.

One thing only the Python loop can do: report MuJoCo's fatal errors. The bindings turn
`mju_error` into a Python exception around their own calls; called from compiled code,
MuJoCo's default handler ends the process. In these worlds the one fatal error a step can
meet is running out of arena for contacts, so a tick is flown compiled only where the
contacts it could make fit in half the arena even at their worst (`PhysicsStepper.fits`):
every geom pair that could touch (`ContactGate.possible_pairs`) making MuJoCo's largest
number of contacts for a pair, each taking `BYTES_PER_CONTACT`, about 2.5 times what a pile
of drones was measured to use per contact (3.1 kB, its constraint rows and solver stack
included). A tick whose collision pass is off whole can make no contact at all.
"""

from __future__ import annotations

import ctypes
import functools
import glob
import os

import mujoco
import numba
import numpy as np
from llvmlite import ir
from numba import types
from numba.extending import intrinsic

from urbansim.actuation import _rotor_step, _rotor_step_air
from urbansim.disturbance import BLOCK, H_CURSOR

BYTES_PER_CONTACT = 8 * 1024
CONTACTS_PER_PAIR = int(mujoco.mjMAXCONPAIR)


@functools.lru_cache(maxsize=None)
def mj_step_address() -> int:
    """The address of MuJoCo's C `mj_step`, from the library the bindings loaded."""
    folder = os.path.dirname(mujoco.__file__)
    found = sorted(glob.glob(os.path.join(folder, "libmujoco.so*")) + glob.glob(os.path.join(folder, "libmujoco*.dylib"))
                   + glob.glob(os.path.join(folder, "mujoco.dll")))
    if not found:
        return 0
    library = ctypes.CDLL(found[0])   # already loaded by the bindings: the same copy
    return int(ctypes.cast(library.mj_step, ctypes.c_void_p).value or 0)


@functools.lru_cache(maxsize=None)
def ncon_offset() -> int | None:
    """Byte offset of `ncon` in this MuJoCo's `mjData`, found on a probe model: the one int
    in the struct's header that equals the contact count in every one of several contact
    states (contact counts that rise and fall, with islands that do not follow them).
    None where no single such int exists."""
    spheres = "".join(f"<body pos='{3 * i} 0 1'><freejoint/><geom type='sphere' size='0.1'/></body>"
                      for i in range(7))
    xml = (f"<mujoco><worldbody><geom type='plane' size='50 50 1'/>{spheres}"
           "<body pos='0 5 1'><freejoint/><geom type='box' size='0.2 0.2 0.2'/></body></worldbody></mujoco>")
    model = mujoco.MjModel.from_xml_string(xml)
    data = mujoco.MjData(model)
    header = _header_length(data)
    if header is None:
        return None
    candidates: set[int] | None = None
    for resting, box in ((7, True), (0, False), (3, False), (1, True), (5, False), (2, True), (2, False)):
        for body in range(7):
            data.qpos[7 * body + 2] = 0.05 if body < resting else 1.0   # a sphere on the plane: one contact
        data.qpos[7 * 7 + 2] = 0.15 if box else 1.0                     # the box on the plane: four
        mujoco.mj_forward(model, data)
        words = np.frombuffer(ctypes.string_at(data._address, header), dtype=np.int32)
        hits = {int(k) * 4 for k in np.flatnonzero(words == data.ncon)}
        candidates = hits if candidates is None else candidates & hits
    return candidates.pop() if candidates is not None and len(candidates) == 1 else None


def _header_length(data: mujoco.MjData) -> int | None:
    """Bytes of `mjData` up to its `time` field (the sizes, `ncon` among them, come before
    it), found by stamping `time` with a value no other field holds; read a little at a
    time, never past the field."""
    stamp = np.float64(0.8125731234567).tobytes()
    data.time = 0.8125731234567
    seen = b""
    while len(seen) < 1 << 22:
        seen += ctypes.string_at(data._address + len(seen), 256)
        at = seen.find(stamp)
        while at >= 0 and at % 8:
            at = seen.find(stamp, at + 1)
        if at >= 0:
            data.time = 0.0
            return at
    return None


@intrinsic
def _call_mj_step(typingctx, function, model, data):  # pragma: no cover - compiled
    """mj_step(model, data) through its address: void (*)(const mjModel*, mjData*)."""
    signature = types.void(types.intp, types.intp, types.intp)

    def codegen(context, builder, sig, args):
        pointer = ir.IntType(8).as_pointer()
        function_type = ir.FunctionType(ir.VoidType(), [pointer, pointer])
        target = builder.inttoptr(args[0], function_type.as_pointer())
        builder.call(target, [builder.inttoptr(args[1], pointer), builder.inttoptr(args[2], pointer)])
        return context.get_dummy_value()

    return signature, codegen


@intrinsic
def _load_int32(typingctx, address):  # pragma: no cover - compiled
    signature = types.int32(types.intp)

    def codegen(context, builder, sig, args):
        return builder.load(builder.inttoptr(args[0], ir.IntType(32).as_pointer()))

    return signature, codegen


@numba.njit(cache=True, inline="always")
def physics_ready(air, airy):  # pragma: no cover - jitted
    """False where the next step needs the air's next block of noise (drawn in Python)."""
    return not (airy and air[H_CURSOR] >= BLOCK)


@numba.njit(cache=True, inline="always")
def physics_step(command, qpos, qvel, xfrc, state, const, fault, air, airy, mj_step, model, data,
                 ncon):  # pragma: no cover - jitted
    """One physics step from compiled code, as `RotorBank.apply(command)` then `mj_step`;
    returns the contact count after it. The arguments after `command` are
    `PhysicsStepper.arguments`, in order."""
    if airy:
        _rotor_step_air(command, qpos, qvel, xfrc, state, const, fault, air)
    else:
        _rotor_step(command, qpos, qvel, xfrc, state, const, fault)
    _call_mj_step(mj_step, model, data)
    return _load_int32(ncon)


class PhysicsStepper:
    """A world's physics, steppable from a compiled kernel (`physics_step`).

    `arguments` is the tuple to pass after the command: the rotor bank's arrays, whether
    the air is on, and the addresses of `mj_step`, the model, the data and its contact
    count. The world must outlive the stepper (the addresses point into its model and data).
    """

    def __init__(self, world) -> None:
        self.world = world
        offset = ncon_offset()
        function = mj_step_address()
        self.available = offset is not None and function != 0
        data_address = world.data._address
        # geom pairs whose worst-case contacts fit in half the arena
        self.pair_budget = int(world.data.narena) // (2 * CONTACTS_PER_PAIR * BYTES_PER_CONTACT)
        self.arguments = (*world.rotors.kernel_arguments, function, world.model._address, data_address,
                          data_address + (offset or 0))

    def fits(self, possible_pairs: int) -> bool:
        """Whether a tick in which at most `possible_pairs` geom pairs can touch may be flown
        compiled: its contacts cannot run the arena out (see the module's docstring)."""
        return self.available and possible_pairs <= self.pair_budget

    def prepare(self) -> None:
        """Draw the air's next block of noise if the next step needs it (what
        `RotorBank.apply` does first)."""
        rotors = self.world.rotors
        if rotors.air is not None and rotors.air.buffer[H_CURSOR] >= BLOCK:
            rotors.air.refill()
