"""The ground every config section stands on: a strict model and the field types they share."""

from __future__ import annotations

from typing import Annotated

from pydantic import BaseModel, ConfigDict, Field

Vec3 = tuple[float, float, float]
NonNeg = Annotated[float, Field(ge=0)]


class Strict(BaseModel):
    # Unknown keys are errors: a typo must not silently fall back to a default.
    model_config = ConfigDict(extra="forbid", frozen=True)


def check_ranges(section: BaseModel, names, prefix: str = "") -> None:
    """Each of `section`'s (min, max) fields `names` in order; a ValueError naming the
    first that is not (its key written `prefix` + name)."""
    for name in names:
        lo, hi = getattr(section, name)
        if not lo <= hi:
            raise ValueError(f"{prefix}{name}: its min {lo} is above its max {hi}")
