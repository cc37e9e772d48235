"""The numpy array aliases the project annotates with, defined once.

A leaf of companion.guidance (it imports only numpy), so every package, guidance included, can
import it without breaking "companion.guidance imports nothing else of the project".
"""

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]
ComplexArray = NDArray[np.complex128]
BoolArray = NDArray[np.bool_]
IntArray = NDArray[np.intp]
Int8Array = NDArray[np.int8]
StrArray = NDArray[np.str_]

__all__ = ["BoolArray", "ComplexArray", "FloatArray", "Int8Array", "IntArray", "StrArray"]
