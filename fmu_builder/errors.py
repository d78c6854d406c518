"""The error the builders raise on purpose (kept apart so that catching it loads no builder)."""


class BuildError(RuntimeError):
    """Compiling or packaging an FMU failed; the message holds the compiler's output."""
