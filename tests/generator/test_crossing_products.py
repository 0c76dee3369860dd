"""The crossing check's C = Phi_q(t) Phi_q(t0)^T, written as sums over the
structural nonzeros two rows share (codegen_c._crossing_products), against
the dense product of matrices with that pattern."""
import re

import numpy as np
import pytest

from generator.codegen_c import _crossing_products


@pytest.mark.parametrize("n, m, density, seed", [(24, 16, 0.15, 0), (5, 4, 0.6, 1),
                                                 (9, 6, 1.0, 2), (7, 3, 0.05, 3)])
def test_products_equal_the_dense_product(n, m, density, seed):
    rng = np.random.default_rng(seed)
    mask = rng.random((m, n)) < density
    mask[0, :] = False                    # a row without nonzeros: its entries stay 0
    pattern = [(r, c) for r in range(m) for c in range(n) if mask[r, c]]
    phi_q = np.where(mask, rng.standard_normal((m, n)), 0.0)
    old = np.where(mask, rng.standard_normal((m, n)), 0.0)
    C = np.zeros(m * m)
    flat_phi_q, flat_old = phi_q.ravel(), old.ravel()
    for line in _crossing_products(n, m, pattern):
        target, terms = re.fullmatch(r"\s*C\[(\d+)\] = (.*);", line).groups()
        total = 0.0
        for a, b in re.findall(r"phi_q\[(\d+)\]\*old\[(\d+)\]", terms):
            total += flat_phi_q[int(a)] * flat_old[int(b)]
        C[int(target)] = total
    np.testing.assert_allclose(C.reshape(m, m), phi_q @ old.T, rtol=1e-13, atol=1e-14)
    # only pairs of rows that share a column are written
    shared = mask.astype(int) @ mask.T.astype(int)
    assert len(_crossing_products(n, m, pattern)) == int(np.count_nonzero(shared))
