"""The firmware kit: what a C ECU needs to speak the DBC, generated from it.

``write_kit(out)`` writes, into one folder:

- ``wheel_loader.h`` / ``.c``: cantools' pack/unpack code with ``use_round`` (without it,
  a value between two raw steps is truncated: one step low);
- ``wheel_loader_kit.h``: per message, the E2E data id when it is protected, its cycle
  time and the mask
  of the bits no signal uses (J1939 sends them as 1; cantools packs 0 there), both from
  the DBC, and ``wheel_loader_kit_fill_unused()``; the staleness limit of a received
  message in cycle times (:class:`bus.codec.Parser`'s, as the Python ECUs use it) and
  each loaderbus trouble code's SPN and FMI (:class:`dbc.diagnostics.Dtc`);
- ``e2e_p1.h`` / ``.c``: the Profile 1 CRC and alive counter (the rule of
  :mod:`bus.e2e`);
- ``loaderbus_vecu.h``: the virtual ECU interface :mod:`loaderbus.vecu` loads;
- ``example_operator.c``: a conforming OPERATOR firmware (``loaderbus conformance --role
  operator`` passes it) driving a scripted manoeuvre.

``build(out, sources, library)`` compiles a firmware into a shared library with gcc.
"""

from __future__ import annotations

import inspect
import shutil
import subprocess
from collections.abc import Sequence
from importlib import resources
from pathlib import Path

from cantools.database.can import Database, Message
from cantools.database.can.c_source import generate

from bus.codec import Parser
from dbc import contract
from dbc.diagnostics import Dtc
from dbc.errors import BadInput, RunError

DATABASE_NAME = "wheel_loader"
#: The kit's own C files (shipped with the package).
C_FILES = ("loaderbus_vecu.h", "e2e_p1.h", "e2e_p1.c", "example_operator.c")
#: Warnings are errors: the kit must build clean as C99.
CFLAGS = ("-std=c99", "-O2", "-Wall", "-Wextra", "-Werror", "-fPIC", "-shared")


def stale_cycles() -> int:
    """How many cycle times after its last good frame a received message is stale: the
    default of :class:`bus.codec.Parser`, the rule every Python ECU receives by."""
    factor = inspect.signature(Parser).parameters["stale_factor"].default
    if int(factor) != factor:
        raise RunError(f"the parser's stale factor {factor} is not a whole number of cycles")
    return int(factor)


def unused_mask(message: Message) -> bytes:
    """Per byte, the bits of ``message`` that no signal occupies (1 = unused)."""
    used = bytearray(message.length)
    for signal in message.signals:
        if signal.byte_order != "little_endian":
            raise BadInput(f"{message.name}.{signal.name}: only Intel byte order is supported")
        for bit in range(signal.start, signal.start + signal.length):
            used[bit // 8] |= 1 << (bit % 8)
    return bytes(0xFF ^ b for b in used)


def kit_header(db: Database) -> str:
    """``wheel_loader_kit.h``: data ids, cycle times and unused-bit masks from the DBC,
    the staleness limit and the trouble codes."""
    lines = [
        "/* Generated from the DBC by `loaderbus firmware-kit`; do not edit. */",
        "#ifndef WHEEL_LOADER_KIT_H",
        "#define WHEEL_LOADER_KIT_H",
        "",
        "#include <stdint.h>",
        "",
        "/* A received message is stale when its last good frame is older than this many of",
        " * its cycle times (bus/codec.py Parser, as the Python ECUs receive). */",
        f"#define WHEEL_LOADER_KIT_STALE_CYCLES ({stale_cycles()}u)",
        "",
        "/* loaderbus's trouble codes (dbc/diagnostics.py Dtc): the SPN and FMI DM1 carries;",
        " * each is reported in the DM1 of the node named after it. */",
    ]
    for dtc in Dtc:
        lines.append(f"#define WHEEL_LOADER_DTC_{dtc.name}_SPN ({int(dtc)}u) /* {dtc.node} */")
        lines.append(f"#define WHEEL_LOADER_DTC_{dtc.name}_FMI ({dtc.fmi}u) /* {dtc.fmi_name} */")
    lines.append("")
    for m in sorted(db.messages, key=lambda m: m.name):
        upper = f"{DATABASE_NAME}_{m.name}".upper()
        data_id = contract.e2e_data_id(m)
        if data_id is not None:
            lines.append(f"#define {upper}_E2E_DATA_ID (0x{data_id:04x}u)")
        if m.cycle_time is not None:
            lines.append(f"#define {upper}_CYCLE_TIME_MS ({int(m.cycle_time)}u)")
        mask = ", ".join(f"0x{b:02x}u" for b in unused_mask(m))
        lines.append(f"static const uint8_t {upper.lower()}_unused_mask[{m.length}] = {{{mask}}};")
    lines += [
        "",
        "/* Set the bits no signal uses to 1 (J1939), after packing, before the CRC. */",
        "static inline void wheel_loader_kit_fill_unused(",
        "    uint8_t *data, const uint8_t *mask, uint8_t length) {",
        "    for (uint8_t i = 0; i < length; ++i) {",
        "        data[i] = (uint8_t)(data[i] | mask[i]);",
        "    }",
        "}",
        "",
        "#endif",
        "",
    ]
    return "\n".join(lines)


def write_kit(out: str | Path) -> list[Path]:
    """Write the kit into ``out`` (created); the files written."""
    folder = Path(out)
    folder.mkdir(parents=True, exist_ok=True)
    db = contract.load_database()
    header, source, _, _ = generate(
        db,
        DATABASE_NAME,
        f"{DATABASE_NAME}.h",
        f"{DATABASE_NAME}.c",
        f"{DATABASE_NAME}_fuzzer.c",
        use_round=True,
    )
    written = {
        f"{DATABASE_NAME}.h": header,
        f"{DATABASE_NAME}.c": source,
        f"{DATABASE_NAME}_kit.h": kit_header(db),
    }
    files = resources.files(__package__).joinpath("c")
    for name in C_FILES:
        written[name] = files.joinpath(name).read_text(encoding="utf-8")
    paths = []
    for name, text in written.items():
        path = folder / name
        path.write_text(text, encoding="utf-8")
        paths.append(path)
    return paths


def compiler() -> str:
    """The C compiler (gcc, or $CC's name when it is gcc-compatible)."""
    found = shutil.which("gcc") or shutil.which("cc")
    if found is None:
        raise RunError("no C compiler found (install gcc)")
    return found


def build(folder: str | Path, sources: Sequence[str | Path], library: str | Path) -> Path:
    """Compile ``sources`` (with the kit's C files in ``folder``) into ``library``."""
    kit = Path(folder)
    out = Path(library)
    cmd = [
        compiler(),
        *CFLAGS,
        "-I",
        str(kit),
        *(str(s) for s in sources),
        str(kit / f"{DATABASE_NAME}.c"),
        str(kit / "e2e_p1.c"),
        "-o",
        str(out),
    ]
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=300, check=False)
    if done.returncode != 0:
        first = (done.stderr.strip().splitlines() or ["(no output)"])[0]
        raise RunError(f"the firmware did not build: {first}")
    return out


def build_example(folder: str | Path, library: str | Path | None = None) -> Path:
    """Write the kit into ``folder`` and build the example OPERATOR firmware there."""
    kit = Path(folder)
    write_kit(kit)
    lib = Path(library) if library is not None else kit / "example_operator.so"
    return build(kit, [kit / "example_operator.c"], lib)
