"""LIGGGHTS seeds: primality (defined once here), the three primes of a run, and the seed rules.

Two rules give a run its base seed (both recorded in RunSpec.seed, both reproducible):
- replicate rule: replicate r of any parameter set takes the r-th block of three primes after the base
  seed. Runs at different parameter values but the same r share seeds (common random numbers: the
  signatures of calib.validate use it so the scatter of a probe pair partly cancels).
- design rule: the seed also depends on the parameter values, so every design point of the classic
  route (and every replicate of it) is its own pile; a shared seed offset would enter every pure
  quadratic coefficient of a CCD and mask lack of fit.
"""

from __future__ import annotations

import hashlib
import json

from calib.errors import UserError

SEED_MAX = 2**31 - 1  # LIGGGHTS' Park-Miller generator takes a positive 32-bit int
_DESIGN_SLOTS = 2_000_000  # design-rule seeds lie in [10007, 10007 + 1000 * slots), below SEED_MAX
_DESIGN_STRIDE = 1000  # a triplet spans about 3 prime gaps (< 100 at this size), so slots never overlap


def is_prime(n: int) -> bool:
    """Deterministic primality (Miller-Rabin with the first 12 prime bases: exact below 3.3e24)."""
    if n < 2:
        return False
    for p in (2, 3, 5, 7, 11, 13, 17, 19, 23, 29, 31, 37):
        if n % p == 0:
            return n == p
    d, s = n - 1, 0
    while d % 2 == 0:
        d, s = d // 2, s + 1
    for a in (2, 3, 5, 7, 11, 13, 17, 19, 23, 29, 31, 37):
        x = pow(a, d, n)
        if x in (1, n - 1):
            continue
        for _ in range(s - 1):
            x = pow(x, 2, n)
            if x == n - 1:
                break
        else:
            return False
    return True


def check_seed(seed, where: str) -> int:
    """A LIGGGHTS base seed: a whole prime above 10000 and below 2^31; else a UserError naming `where`."""
    if isinstance(seed, bool) or not isinstance(seed, int):
        raise UserError(f"{where}: {seed!r} is not a whole number; use a prime above 10000, e.g. 10007")
    if not (10000 < seed <= SEED_MAX and is_prime(seed)):
        hint = next_prime(max(seed, 10007)) if seed < SEED_MAX - 1000 else 10007
        raise UserError(f"{where}: {seed} is refused by LIGGGHTS: use a prime above 10000, e.g. {hint}")
    return seed


def next_prime(n: int) -> int:
    """Smallest prime strictly greater than n."""
    n += 1
    while not is_prime(n):
        n += 1
    return n


def primes_from(seed: int, n: int) -> list[int]:
    """n distinct primes starting at `seed` (or the next prime after it)."""
    out = [seed if is_prime(seed) else next_prime(seed)]
    while len(out) < n:
        out.append(next_prime(out[-1]))
    return out


def seed_triplet(seed: int) -> tuple[int, int, int]:
    """Three distinct primes > 10000 for LIGGGHTS' template, distribution and insertion seeds."""
    a = seed if is_prime(seed) else next_prime(seed)
    b = next_prime(a)
    return a, b, next_prime(b)


def replicate_seed(seed: int, replicate: int) -> int:
    """Replicate rule: base seed of replicate r, every replicate with its own three primes."""
    s = seed
    for _ in range(3 * replicate):
        s = next_prime(s)
    return s


def design_seed(seed: int, values: dict, replicate: int = 0) -> int:
    """Design rule: a prime base seed from the base seed, the parameter values (12 significant digits)
    and the replicate index. Two different runs share a seed slot with probability ~ n^2 / 4e6 (6e-4
    for 50 runs); every base seed gives another set."""
    point = {k: float(f"{float(v):.12g}") for k, v in sorted(values.items())}
    text = json.dumps({"base": int(seed), "values": point, "replicate": int(replicate)}, sort_keys=True)
    slot = int.from_bytes(hashlib.sha256(text.encode()).digest()[:8], "big") % _DESIGN_SLOTS
    start = 10007 + _DESIGN_STRIDE * slot
    return start if is_prime(start) else next_prime(start)
