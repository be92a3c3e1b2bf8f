"""What every benchmark script shares: the run header, JSON output, device memory count."""
from __future__ import annotations

import datetime
import json
import platform
import sys
from collections.abc import Iterator
from pathlib import Path

import warp as wp

import warpdem as wd


def run_header() -> dict:
    """Date (UTC), the command line, versions, the engine's location and host of this run."""
    return {
        "date": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
        "command": " ".join([sys.executable.split("/")[-1]] + sys.argv),
        "warp_version": wp.__version__,
        "warpdem_version": wd.__version__,
        "warpdem_path": str(Path(wd.__file__).resolve().parent),
        "host": platform.node(),
    }


def emit(doc: dict, out: str | None) -> None:
    """Print the JSON document, and write it to ``out`` too when given."""
    text = json.dumps(doc, indent=2)
    print(text)
    if out:
        with open(out, "w") as fh:
            fh.write(text + "\n")


def _arrays(obj, seen: set, depth: int = 0) -> Iterator[wp.array]:
    """wp.arrays reachable from obj's attributes (and lists/tuples/dicts of them, and
    warpdem-owned sub-objects such as the solver's cell grid or a warpdem wp.struct, to depth 3)."""
    if depth > 3:
        return
    stack = list(vars(obj).values()) if hasattr(obj, "__dict__") else []
    while stack:
        v = stack.pop()
        if isinstance(v, wp.array):
            key = (v.ptr, v.capacity) if v.ptr else id(v)
            if key not in seen:
                seen.add(key)
                yield v
        elif isinstance(v, (list, tuple)):
            stack.extend(v)
        elif isinstance(v, dict):
            stack.extend(v.values())
        elif hasattr(v, "__dict__") and any(c.__module__.startswith("warpdem") for c in type(v).__mro__):
            yield from _arrays(v, seen, depth + 1)


def device_bytes(*objs) -> list[int]:
    """Bytes (sum of ``capacity``) of the device arrays of each object, each array counted once
    (the first object that holds it wins)."""
    seen: set = set()
    return [sum(a.capacity for a in _arrays(o, seen)) for o in objs]


def contact_list(state):
    """The state's :class:`warpdem.contacts.ContactList`, or, for an engine that kept the list's
    arrays on the State itself (``reference_q``, ``half_list``, ... there), the state."""
    held = getattr(state, "contact_list", None)
    return state if held is None or callable(held) else held


def list_entries(state) -> tuple:
    """``(i, partner, active, history)`` of every listed entry, whichever engine made ``state``."""
    held = contact_list(state)
    return state.contact_list() if held is state else held.entries()


def list_slots(state) -> int:
    """Slots of the contact list's storage (laid out, spilled and free), whichever engine made ``state``."""
    held = contact_list(state)
    return (state.contact if held is state else held.entry).shape[0]
