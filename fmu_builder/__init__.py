"""Native FMI 2.0 co-simulation FMUs from CasADi functions: one mechanism for every FMU."""

from .spec import SAMPLE_TIME, FmuSpec, FmuVariable, ParameterCheck, Sizes

__all__ = ["SAMPLE_TIME", "FmuSpec", "FmuVariable", "ParameterCheck", "Sizes", "build_fmu"]


def __getattr__(name: str):
    # The builder imports fmpy: only those who build pay for it, not the models that import the spec.
    if name == "build_fmu":
        from .build import build_fmu

        return build_fmu
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
