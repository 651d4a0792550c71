"""cffi builder for the native kernels (API mode, out of line, C++17).

The declarations come from ``csrc/madrl.h`` between ``// BEGIN_CDEF`` and ``// END_CDEF``: the
header is the single source of truth, nothing is retyped here.  Set ``MADRL_SANITIZE=1`` to build
with AddressSanitizer and UndefinedBehaviorSanitizer (``make sanitize``).
"""

import os
from pathlib import Path

from cffi import FFI

ROOT = Path(__file__).resolve().parent.parent
CSRC = ROOT / "csrc"


def read_sources(listing: Path) -> list[str]:
    """The kernel sources, one file name per line of ``csrc/SOURCES`` (the Makefile's sanitizer
    builds read the same list)."""
    return [line.strip() for line in listing.read_text().splitlines() if line.strip()]


SOURCES = read_sources(CSRC / "SOURCES")


def read_cdef(header: Path) -> str:
    text = header.read_text()
    begin, end = text.index("// BEGIN_CDEF"), text.index("// END_CDEF")
    return text[begin + len("// BEGIN_CDEF") : end]


def compile_args() -> tuple[list[str], list[str]]:
    # No FMA contraction: kernels must round exactly like the plain-Python references.
    flags = ["-std=c++17", "-fvisibility=hidden", "-pthread", "-Wall", "-Wextra"]
    flags.append("-ffp-contract=off")
    if os.environ.get("MADRL_SANITIZE") == "1":
        san = ["-fsanitize=address,undefined", "-fno-sanitize-recover=undefined"]
        return flags + ["-O1", "-g", "-fno-omit-frame-pointer"] + san, san
    return flags + ["-O3", "-DNDEBUG"], []


compile_flags, link_flags = compile_args()
ffibuilder = FFI()
ffibuilder.cdef(read_cdef(CSRC / "madrl.h"))
ffibuilder.set_source(
    "madrl_fast._madrl",
    '#include "madrl.h"',
    source_extension=".cpp",
    # Relative to the project root, where setup.py and the Makefile run.
    sources=[os.path.relpath(CSRC / name, Path.cwd()) for name in SOURCES],
    include_dirs=[str(CSRC)],
    depends=[str(p) for p in sorted(CSRC.glob("*.*pp")) + [CSRC / "madrl.h", CSRC / "SOURCES"]],
    extra_compile_args=compile_flags,
    extra_link_args=["-pthread"] + link_flags,
    libraries=["stdc++", "box2d"],  # box2d: Debian's libbox2d-dev (Box2D 2.4)
)

if __name__ == "__main__":
    ffibuilder.compile(verbose=True)
