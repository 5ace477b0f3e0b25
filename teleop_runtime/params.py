"""The core's parameter table (:mod:`teleop_core.params`) as pydantic field constraints: one
bound, one default and one description for the REST configuration, the bench's cases, the
scripted runs and the settings (``Annotated[float, limits(params.DELAY_S)]``)."""

from __future__ import annotations

from pydantic import Field
from pydantic.fields import FieldInfo

from teleop_core.params import Param


def limits(p: Param) -> FieldInfo:
    """The parameter's bounds, finiteness and description (meaning and unit) as a ``Field``."""
    unit = f" [{p.unit}]" if p.unit else ""
    info: FieldInfo = Field(
        gt=p.gt, ge=p.ge, lt=p.lt, le=p.le, allow_inf_nan=False, description=p.doc + unit
    )
    return info
