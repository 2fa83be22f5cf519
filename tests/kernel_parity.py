"""What the compiled-path tests share: one scenario on the numpy and on the numba path, started
alike, advanced alike, and failing alike (the two paths must give the same numbers)."""

from __future__ import annotations

from regionform.engine import kernels
from regionform.engine.core import Engine
from regionform.errors import DivergenceError


def numpy_and_numba_engines(scenario, monkeypatch, compiled=None, **options):
    """(numpy engine, numba engine) of ``scenario``; ``compiled``: the stepper class the numba
    engine must have chosen; ``options`` go to both Engine()s (skin=...)."""
    monkeypatch.setenv(kernels.KERNEL_ENV, "numpy")
    slow = Engine(scenario, **options)
    monkeypatch.setenv(kernels.KERNEL_ENV, "numba")
    fast = Engine(scenario, **options)
    assert (slow.kernel_name, fast.kernel_name) == ("numpy", "numba")
    if compiled is not None:
        assert isinstance(fast.stepper, compiled), type(fast.stepper).__name__
    return slow, fast


def advance_both_from(engines, q, v, theta_hat, theta, span: float = 0.02) -> list:
    """Start every engine from the same state and advance it over ``span``: its divergence
    message, or None. A violent random start may diverge: the paths must then fail alike."""
    failures = []
    for engine in engines:
        engine.q, engine.v, engine.theta_hat, engine.theta = q.copy(), v.copy(), theta_hat.copy(), theta.copy()
        engine.pairs.invalidate()
        try:
            engine.advance(0.0, span)
            failures.append(None)
        except DivergenceError as exc:
            failures.append(str(exc))
    return failures


def crossing_calls(engines, q, v, theta_hat, theta, compare, r: float = 0.3, calls: int = 4,
                   span: float = 0.1) -> list[set]:
    """Start every engine from the same state and advance them alike, ``calls`` times by ``span``,
    calling ``compare(*engines)`` after each: the pairs of the last engine within r (in the
    plane) after each call, so that a test can check that pairs came within r and left."""

    def within_r(engine):
        d = engine.q[engine.pairs.i, :2] - engine.q[engine.pairs.j, :2]
        return {(i, j) for i, j, close in zip(engine.pairs.i, engine.pairs.j, (d * d).sum(1) < r * r) if close}

    for engine in engines:
        engine.q, engine.v, engine.theta_hat, engine.theta = q.copy(), v.copy(), theta_hat.copy(), theta.copy()
        engine.pairs.invalidate()
    seen = []
    for k in range(calls):
        for engine in engines:
            engine.advance(span * k, span)
        seen.append(within_r(engines[-1]))
        compare(*engines)
    return seen


def host_turns_the_region(engines, steps: int) -> None:
    """Advance every engine 0.02 s, then let a host turn and shrink its region (the FMU's
    reference.angle ... inputs, Engine.set_external_motion) for ``steps`` steps of 0.01 s; each
    engine stays on its own path (the first numpy, the second numba)."""
    for engine, path in zip(engines, ("numpy", "numba")):
        engine.advance(0.0, 0.02)
        engine.set_external_motion(True, angle=0.3, omega=1.5, omega_dot=-0.5, scale=1.1, scale_rate=-0.2,
                                   scale_accel=0.1)
        assert engine.kernel_name == path
        for k in range(steps):
            engine.advance(0.02 + 0.01 * k, 0.01)


def divergence_messages(engines, steps: int, h: float = 0.01) -> list[str]:
    """Each engine's divergence message, stepping from t = 0 by ``h`` until it diverges (within
    ``steps`` steps, else AssertionError)."""
    messages = []
    for engine in engines:
        for k in range(steps):
            try:
                engine.advance(h * k, h)
            except DivergenceError as exc:
                messages.append(str(exc))
                break
        else:
            raise AssertionError(f"no divergence within {steps} steps")
    return messages
