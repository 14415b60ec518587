"""Type aliases of the package's annotations (internal).

>>> import numpy as np
>>> x: FloatArray = np.zeros(3)
"""

from __future__ import annotations

import os

import numpy as np
import numpy.typing as npt

#: a float64 array (the package's arrays are float64 throughout)
FloatArray = npt.NDArray[np.float64]
#: an integer array (indices, counts)
IntArray = npt.NDArray[np.intp]
#: a file or folder path
PathLike = str | os.PathLike[str]
