"""The one exception type sphprep raises for bad input (the CLI turns it into a one-line message),
and the argument checks shared by every layer."""


class SphprepError(Exception):
    """A refusal: the message says what is wrong and what to do about it."""


def check_h(h: object, where: str = "") -> float:
    """The support radius as a float, or a refusal: h must be a finite positive length.

    The one validation of h (scenes, tables, exact blocks, the reference and the evaluator use it);
    ``where`` prefixes the message (e.g. the file the value came from).
    """
    try:
        value = float(h)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        value = float("nan")
    if not (value == value and value > 0 and value != float("inf")):
        prefix = f"{where}: " if where else ""
        raise SphprepError(f"{prefix}support radius h must be a positive length, got {h}")
    return value
