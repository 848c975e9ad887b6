"""The scalar kernels of :mod:`imujoint.scalar` under their former name (they moved there so that
:mod:`factors` and :mod:`imujoint.angles` can use them; arrows point down)."""

from imujoint.scalar import atan2, atan_pos, half_angle, qmul, rotate, wrap, wrap_mod

__all__ = ["qmul", "rotate", "wrap", "wrap_mod", "atan_pos", "atan2", "half_angle"]
