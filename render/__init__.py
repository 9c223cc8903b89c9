"""focalstack renderer: Mitsuba 3 sensor plugins for the transparent focal stack.

Importing this package points Dr.Jit at a usable libLLVM (see :mod:`render.llvm`)
before anything imports Dr.Jit. Mitsuba itself is imported only when a variant is
chosen, so ``import render`` stays cheap.
"""

from . import llvm

llvm.configure()
