"""The one exception type users see: a message that says what is wrong and how to fix it."""


class ImapError(Exception):
    """A user-facing error; the CLI prints its message on one line and exits with code 2."""

    def __init__(self, message: object = "") -> None:
        text = str(message)  # one line, whatever a wrapped library's message held
        super().__init__(" ".join(text.split()) if "\n" in text else text)


#: Upper bounds of the counts every command takes: far beyond any real run, low enough that a mistyped
#: exponent is one clear error instead of a traceback, a crash or a budget of centuries.
MAX_SEED = 2**32 - 1  # what numpy, torch and the environments' resets all take
MAX_STEPS = 10**11  # environment steps of one run (2M take ~7 minutes here)
MAX_EPISODES = 10**7
MAX_ENVS = 4096
MAX_THREADS = 256


def check_range(
    flag: str,
    value: float,
    low: float | None = None,
    high: float | None = None,
    *,
    low_open: bool = False,
    integer: bool = False,
) -> None:
    """An ImapError naming ``flag`` unless ``value`` is a finite number in the range (closed unless
    ``low_open``); ``integer`` also asks for a whole number."""
    import math

    kind = "an integer" if integer else "a finite number"
    if isinstance(value, bool) or not isinstance(value, (int, float)) or (integer and not isinstance(value, int)):
        raise ImapError(f"{flag} must be {kind}, got {value!r}")
    if not math.isfinite(value):
        raise ImapError(f"{flag} must be {kind}, got {value}")
    if low is not None and (value <= low if low_open else value < low):
        raise ImapError(f"{flag} must be {'>' if low_open else '≥'} {low:g}, got {value:g}")
    if high is not None and value > high:
        raise ImapError(f"{flag} must be ≤ {high:g}, got {value:g}")


def check_field_types(cfg: object, skip: tuple[str, ...] = ()) -> None:
    """Each dataclass field of ``cfg`` whose default is a bool or a string holds one (fields in ``skip``
    take other values too and are checked by their owner)."""
    import dataclasses

    for f in dataclasses.fields(cfg):  # type: ignore[arg-type]
        if f.name in skip:
            continue
        value, flag = getattr(cfg, f.name), "--" + f.name.replace("_", "-")
        if isinstance(f.default, bool) and not isinstance(value, bool):
            raise ImapError(f"{flag} must be true or false, got {value!r}")
        if isinstance(f.default, str) and not isinstance(value, str):
            raise ImapError(f"{flag} must be a name, got {value!r}")
