import numpy as np
import pytest

from flowsim.lbm.kernels import D2Q9, D3Q19, stream_collide_kernel


@pytest.mark.parametrize("info,name", [(D2Q9, "D2Q9"), (D3Q19, "D3Q19")])
def test_stencil_order_matches_lbmpy(info, name):
    lbmpy = pytest.importorskip("lbmpy", reason="needs the lbm extra: pip install 'prc-companion[lbm]'")
    LBStencil, Stencil = lbmpy.LBStencil, lbmpy.Stencil

    st = LBStencil(getattr(Stencil, name))
    assert np.array_equal(np.array(list(st)), info.c)
    assert abs(info.w.sum() - 1.0) < 1e-12
    # second moment isotropy: sum w c_a c_b = delta_ab / 3
    assert np.allclose(np.einsum("q,qa,qb->ab", info.w, info.c, info.c), np.eye(info.d) / 3)
    assert np.array_equal(info.c[info.opposite], -info.c)


def test_kernel_is_cached_in_process():
    a = stream_collide_kernel("D2Q9")
    b = stream_collide_kernel("D2Q9")
    assert a is b


def test_unknown_stencil_is_refused():
    with pytest.raises(ValueError, match="unknown stencil"):
        stream_collide_kernel.__wrapped__("D3Q27")
