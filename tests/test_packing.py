"""Packing pytrees into few arrays for host mode: `Packer` (one (B, N) array of one dtype)
and `Bundle` (one array per dtype, large leaves apart) give back every leaf bit for bit,
with its shape and dtype, on the host and inside a jitted function."""
import jax
import jax.numpy as jnp
import numpy as np

from enginesim.execution.packing import Bundle, Packer


def tree(b=3):
    rng = np.random.default_rng(0)
    return {"i": np.array([[np.iinfo(np.int32).max, np.iinfo(np.int32).min]] * b, np.int32),
            "u": rng.integers(0, 2**32, (b,), dtype=np.uint32),
            "f": rng.standard_normal((b, 2, 3)).astype(np.float32),
            "g": np.array([1.5, -0.0, np.nan][:b], np.float32),
            "flag": np.array([True, False, True][:b]),
            "ring": rng.standard_normal((b, 10, 7)).astype(np.float32)}     # 70 values a row: apart


def same(a, b):
    la, lb = jax.tree.leaves(a), jax.tree.leaves(b)
    return len(la) == len(lb) and all(np.asarray(x).dtype == np.asarray(y).dtype and
                                      np.asarray(x).shape == np.asarray(y).shape and
                                      np.asarray(x).tobytes() == np.asarray(y).tobytes()
                                      for x, y in zip(la, lb))


def test_bundle_packs_one_array_per_dtype_and_keeps_large_leaves_apart():
    t = tree()
    b = Bundle.of(t)
    arrays = b.pack(t)
    # int32, uint32, float32 (2 x 3 + 1 values a row) and bool groups, then the ring as it is
    assert sorted((a.dtype.name, a.shape) for a in arrays[:-1]) == sorted(
        [("int32", (3, 2)), ("uint32", (3, 1)), ("float32", (3, 7)), ("bool", (3, 1))])
    assert arrays[-1] is t["ring"]
    assert same(b.unpack(arrays), t)


def test_bundle_round_trip_inside_jit_is_bit_exact():
    t = tree()
    b = Bundle.of(t)
    out = jax.jit(lambda arrs: b.pack(jax.tree.map(lambda x: x, b.unpack(arrs, jnp)), jnp))(b.pack(t))
    assert same(b.unpack(out), t)


def test_unbatched_bundle_gives_leaves_back_without_a_batch_axis():
    params = {"dt_s": np.float32(1e-3), "table": np.arange(12, dtype=np.float32).reshape(3, 4)}
    b = Bundle.of(params, batched=False)
    arrays = b.pack(params)
    assert [a.shape for a in arrays] == [(1, 13)]
    back = b.unpack(arrays)
    assert back["dt_s"].shape == () and back["table"].shape == (3, 4)
    assert same(back, params)


def test_packer_casts_to_one_dtype_and_back():
    t = {"on": np.array([True, False]), "n": np.array([3, -4], np.int32), "x": np.array([[0.5], [2.0]])}
    p = Packer.of(t)
    arr = p.pack(t, dtype=np.float32)
    assert arr.shape == (2, 3) and arr.dtype == np.float32
    assert same(p.unpack(arr), t)


def test_put_places_the_same_leaves_as_a_device_put_split_or_replicated():
    """`devices.put` (packed per dtype, unpacked on the devices) against `jax.device_put` of
    the tree itself: every leaf's bits, shape, dtype and sharding."""
    from enginesim.execution.devices import put, replicated
    from jax.sharding import NamedSharding, PartitionSpec
    devs = jax.local_devices()[:2]
    mesh = jax.sharding.Mesh(np.asarray(devs), ("batch",))
    t = tree(b=2)                          # one row a device on two
    t["f"] = t["f"] * 1e30                 # values a cast through another dtype would change
    rows = NamedSharding(mesh, PartitionSpec("batch"))
    for tr, sharding, batched in ((t, rows, True),
                                  ({"dt_s": np.float64(1e-3), "n": np.int32(7), "grid": np.arange(6.0).reshape(2, 3)},
                                   replicated(devs), False)):
        got, want = put(tr, sharding, batched=batched), jax.device_put(tr, sharding)
        assert same(got, want)
        for g, w in zip(jax.tree.leaves(got), jax.tree.leaves(want)):
            assert g.sharding.is_equivalent_to(w.sharding, g.ndim), (g.sharding, w.sharding)
