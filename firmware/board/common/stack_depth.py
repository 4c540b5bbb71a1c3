"""The deepest stack of the image, from GCC's -fcallgraph-info=su call graphs (the .ci files of a build).

    python3 stack_depth.py BUILD/obj [--json]

Each function's frame is its -fstack-usage figure; the deepest path is the largest sum of frames along
a call chain from an entry point (Reset_Handler -> main, and each exception handler: every function
named *_Handler, the names a board's vector table uses), plus, for the main stack, the deepest handler
above it and the exception frame the Cortex-M pushes (8 words) for it: the handlers all have one
priority (each board's board.c), so they never nest.  A frame GCC marks "dynamic"
or a call it cannot see (through a pointer) makes the figure a lower bound: both are reported.
No dependencies beyond the standard library (a board build runs it with any python3).
"""
from __future__ import annotations

import json
import re
import sys
from pathlib import Path

EXC_FRAME = 32   # bytes: r0-r3, r12, lr, pc, xpsr
NODE = re.compile(r'node: \{ title: "([^"]+)" label: "([^"]*)"')
EDGE = re.compile(r'edge: \{ sourcename: "([^"]+)" targetname: "([^"]+)"')


def _name(title: str) -> str:
    return title.rsplit(":", 1)[-1] if ":" in title else title


def load(obj_dir: Path):
    frames: dict[str, int] = {}
    dynamic: set[str] = set()
    edges: dict[str, set[str]] = {}
    for ci in sorted(obj_dir.glob("*.ci")):
        for line in ci.read_text().splitlines():
            m = NODE.search(line)
            if m:
                title, label = m.groups()
                b = re.search(r"(\d+) bytes \((\w+)", label)
                if b:   # a function defined in this unit (others are declarations)
                    key = _name(title)
                    frames[key] = max(frames.get(key, 0), int(b.group(1)))
                    if b.group(2) != "static":
                        dynamic.add(key)
                continue
            m = EDGE.search(line)
            if m:
                edges.setdefault(_name(m.group(1)), set()).add(_name(m.group(2)))
    return frames, dynamic, edges


def deepest(root: str, frames, edges, path=()) -> tuple[int, list[str]]:
    if root in path:
        raise ValueError(f"recursion: {' -> '.join(path + (root,))}")
    best, chain = 0, []
    for callee in edges.get(root, ()):
        d, c = deepest(callee, frames, edges, path + (root,))
        if d > best:
            best, chain = d, c
    return frames.get(root, 0) + best, [root] + chain


def main(argv: list[str]) -> int:
    obj = Path(argv[1])
    frames, dynamic, edges = load(obj)
    unknown = sorted({c for cs in edges.values() for c in cs if c not in frames and not c.startswith("__")})
    main_d, main_c = deepest("Reset_Handler", frames, edges)
    isr = {h: deepest(h, frames, edges) for h in sorted(frames) if h.endswith("_Handler") and h != "Reset_Handler"}
    isr_d, isr_h = max(((d, h) for h, (d, _) in isr.items()), default=(0, None))
    total = main_d + EXC_FRAME + isr_d
    report = {"deepest_bytes": total, "main_path_bytes": main_d, "main_path": main_c,
              "deepest_handler": isr_h, "handler_bytes": isr_d, "exception_frame_bytes": EXC_FRAME,
              "dynamic_frames": sorted(dynamic), "calls_without_frames": unknown}
    if "--json" in argv:
        print(json.dumps(report, indent=2))
    else:
        print(f"deepest stack: {total} bytes = main path {main_d} ({' -> '.join(main_c)}) + exception frame "
              f"{EXC_FRAME} + handler {isr_h} {isr_d}")
        if dynamic or unknown:
            print(f"lower bound: dynamic frames {sorted(dynamic)}, calls without a frame {unknown}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv))
