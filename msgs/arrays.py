"""Array fields of the wire models: numpy arrays with a declared dtype, shape and policy.

A field is declared as ``Annotated[NDArray[np.float32], ArraySpec("float32", (None, 3))]``.
Validation checks the dtype (a same-kind cast is applied, float64 -> float32 for instance),
the shape (``None`` is a free dimension), a minimum row count and, where the spec asks, that
every value is finite. The validated array is C-contiguous, little-endian and read-only (a
read-only *view*: the producer must not mutate the array it handed over afterwards).

On the wire (:mod:`bridgenav.msgs.codec`) an array is never a JSON list: the JSON body holds
a placeholder ``{"$array": i}`` and the raw buffer travels beside it. A decoded field must be
a placeholder, and its buffer must have exactly the declared dtype: the same-kind cast is
for producers in this process, never for bytes off the wire (a uint8 buffer widened to
float64 would cost 8x the frame's size). Outside the codec,
``model_dump_json()`` renders arrays as nested lists for debugging.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray
from pydantic import GetCoreSchemaHandler, GetJsonSchemaHandler
from pydantic.json_schema import JsonSchemaValue
from pydantic_core import core_schema

__all__ = ["ARRAY_DTYPES", "DECODE_CONTEXT", "DECODE_USED", "ENCODE_CONTEXT", "ArraySpec"]

#: dtypes allowed on the wire, by their little-endian ``dtype.str``.
ARRAY_DTYPES: dict[str, np.dtype] = {
    np.dtype(n).newbyteorder("<").str: np.dtype(n).newbyteorder("<")
    for n in ("float32", "float64", "int32", "int64", "uint8", "uint32", "bool")
}

#: Serialization-context key: the codec passes a list, the serializer appends arrays to it.
ENCODE_CONTEXT = "bridgenav.msgs.arrays.out"
#: Validation-context key: the codec passes the list of decoded buffers, indexed by placeholder.
DECODE_CONTEXT = "bridgenav.msgs.arrays.in"
#: Validation-context key: a set the validator adds each resolved placeholder index to.
DECODE_USED = "bridgenav.msgs.arrays.used"


@dataclass(frozen=True, slots=True)
class ArraySpec:
    """Declares an array field: dtype, shape (``None`` = any length), ``min_rows``, ``finite``.

    Examples
    --------
    >>> from typing import Annotated
    >>> from pydantic import BaseModel
    >>> class M(BaseModel):
    ...     xy: Annotated[NDArray[np.float64], ArraySpec("float64", (None, 2))]
    >>> M(xy=[[0, 1], [2, 3]]).xy.dtype.name
    'float64'
    """

    dtype: str
    shape: tuple[int | None, ...]
    min_rows: int = 0
    finite: bool = True
    np_dtype: np.dtype = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        dt = np.dtype(self.dtype).newbyteorder("<")
        if dt.str not in ARRAY_DTYPES:
            raise ValueError(f"dtype {self.dtype!r} cannot travel on the wire")
        if not self.shape:
            raise ValueError("an array field needs at least one dimension")
        object.__setattr__(self, "np_dtype", ARRAY_DTYPES[dt.str])

    def describe(self) -> str:
        dims = ", ".join("N" if d is None else str(d) for d in self.shape)
        return f"({dims}) {self.dtype}"

    # -- pydantic hooks ------------------------------------------------------------------
    def __get_pydantic_core_schema__(
        self, source: Any, handler: GetCoreSchemaHandler
    ) -> core_schema.CoreSchema:
        return core_schema.with_info_plain_validator_function(
            self._validate,
            serialization=core_schema.plain_serializer_function_ser_schema(
                self._serialize, info_arg=True, when_used="json"
            ),
        )

    def __get_pydantic_json_schema__(
        self, schema: core_schema.CoreSchema, handler: GetJsonSchemaHandler
    ) -> JsonSchemaValue:
        return {
            "type": "object",
            "description": f"array {self.describe()}, raw little-endian bytes on the wire",
        }

    def _validate(self, value: Any, info: core_schema.ValidationInfo) -> NDArray[Any]:
        ctx = info.context
        if isinstance(ctx, dict) and DECODE_CONTEXT in ctx:
            value = _resolve_placeholder(value, ctx)
            if value.dtype != self.np_dtype:
                raise ValueError(f"expected dtype {self.dtype} for an array {self.describe()}, "
                                 f"got a {value.dtype} buffer (never widened on the wire)")
        elif isinstance(value, dict):
            raise ValueError("an array placeholder is only valid inside an encoded message")
        arr = self.coerce(value)
        if not arr.flags.writeable and arr.flags.c_contiguous:
            return arr
        view = arr.view()
        view.flags.writeable = False
        return view

    def coerce(self, value: Any) -> NDArray[Any]:
        """Return ``value`` as a C-contiguous little-endian array satisfying the spec.

        Raises ``ValueError`` (pydantic reports it as a validation error) naming the problem.
        """
        want = self.np_dtype
        if isinstance(value, np.ndarray) and value.dtype == want and value.flags.c_contiguous:
            arr = value  # the decoder's buffers and most producers' arrays: no work
        else:
            arr = np.ascontiguousarray(self._cast(value, want))
        shape = arr.shape
        if len(shape) != len(self.shape) or any(
            d is not None and d != n for d, n in zip(self.shape, shape, strict=True)
        ):
            raise ValueError(f"expected an array {self.describe()}, got shape {shape}")
        if shape[0] < self.min_rows:
            raise ValueError(
                f"expected at least {self.min_rows} rows in an array {self.describe()}, "
                f"got {shape[0]}"
            )
        if self.finite and want.kind == "f" and arr.size and not _all_finite(arr):
            raise ValueError(f"array {self.describe()} holds NaN or Inf")
        return arr

    def _cast(self, value: Any, want: np.dtype) -> NDArray[Any]:
        from_list = not isinstance(value, np.ndarray)
        try:
            arr = np.asarray(value)
        except (TypeError, ValueError) as err:  # ragged nested lists
            raise ValueError(f"expected an array {self.describe()}: {err}") from err
        if arr.dtype != want:
            if arr.dtype == object or not (
                np.can_cast(arr.dtype, want, casting="same_kind")
                or (from_list and arr.size == 0)
            ):
                raise ValueError(
                    f"expected dtype {self.dtype} for an array {self.describe()}, got {arr.dtype}"
                )
            arr = arr.astype(want)
        if arr.size == 0 and arr.ndim == 1 and len(self.shape) > 1 and None not in self.shape[1:]:
            arr = arr.reshape((0, *self.shape[1:]))  # [] is an empty (0, 3) cloud
        return arr

    @staticmethod
    def _serialize(value: NDArray[Any], info: Any) -> Any:
        ctx = info.context
        if isinstance(ctx, dict) and ENCODE_CONTEXT in ctx:
            out: list[NDArray[Any]] = ctx[ENCODE_CONTEXT]
            out.append(value)
            return {"$array": len(out) - 1}
        return value.tolist()


def _all_finite(arr: NDArray[np.floating]) -> bool:
    flat = arr.reshape(-1)
    if flat.size >= 4096:
        # The sum of squares (one BLAS pass, no temporary) is finite only if every value is:
        # NaN or +-Inf anywhere makes it NaN or Inf. 300k x 3 float32: 0.055 ms against
        # 0.070 ms for isfinite().all(). A non-finite sum may also be a finite overflow
        # (|x| > 1e19 in float32), so that case is decided exactly below.
        with np.errstate(over="ignore", invalid="ignore"):
            sum_sq = np.dot(flat, flat)
        if np.isfinite(sum_sq):
            return True
    return bool(np.isfinite(flat).all())


def _resolve_placeholder(value: Any, ctx: dict[str, Any]) -> NDArray[Any]:
    if (not isinstance(value, dict) or set(value) != {"$array"}
            or type(value["$array"]) is not int):
        raise ValueError("expected an array placeholder {\"$array\": i} (arrays travel as "
                         "buffers, never as JSON)")
    buffers: list[NDArray[Any]] = ctx[DECODE_CONTEXT]
    used: set[int] = ctx[DECODE_USED]
    i = value["$array"]
    if not 0 <= i < len(buffers):
        raise ValueError(f"array placeholder {i} refers to no buffer (have {len(buffers)})")
    if i in used:
        raise ValueError(f"array buffer {i} is referenced twice")
    used.add(i)
    return buffers[i]
