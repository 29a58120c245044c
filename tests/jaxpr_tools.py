"""Test helper: the equations and primitives of a function's jaxpr, sub-jaxprs (jit, scan, cond, custom_jvp)
included."""

import collections
from collections.abc import Iterator

import jax


def equations(fn, *args) -> Iterator:
    """Every equation of ``jax.make_jaxpr(fn)(*args)``, walking nested jaxprs (depth first)."""

    def walk(jaxpr):
        for eqn in jaxpr.eqns:
            yield eqn
            for p in eqn.params.values():
                for sub in p if isinstance(p, list | tuple) else [p]:
                    if hasattr(sub, "eqns"):
                        yield from walk(sub)
                    elif hasattr(sub, "jaxpr") and hasattr(sub.jaxpr, "eqns"):
                        yield from walk(sub.jaxpr)

    yield from walk(jax.make_jaxpr(fn)(*args).jaxpr)


def primitive_counts(fn, *args) -> collections.Counter:
    """``Counter`` of primitive names in ``jax.make_jaxpr(fn)(*args)``, walking nested jaxprs."""
    return collections.Counter(eqn.primitive.name for eqn in equations(fn, *args))
