"""Test helper: the primitives a function's jaxpr holds, sub-jaxprs (jit, scan, cond, custom_jvp) included."""

import collections

import jax


def primitive_counts(fn, *args) -> collections.Counter:
    """``Counter`` of primitive names in ``jax.make_jaxpr(fn)(*args)``, walking nested jaxprs."""
    counts = collections.Counter()

    def walk(jaxpr):
        for eqn in jaxpr.eqns:
            counts[eqn.primitive.name] += 1
            for p in eqn.params.values():
                for sub in p if isinstance(p, list | tuple) else [p]:
                    if hasattr(sub, "eqns"):
                        walk(sub)
                    elif hasattr(sub, "jaxpr") and hasattr(sub.jaxpr, "eqns"):
                        walk(sub.jaxpr)

    walk(jax.make_jaxpr(fn)(*args).jaxpr)
    return counts
