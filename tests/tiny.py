"""Model sizes small enough for the tests to train in seconds, and small helpers (shared by the test modules)."""

TINY = dict(
    backbone_dim=64,
    lowdim_hidden=64,
    gcn_hidden=32,
    gcn_layers=2,
    head_hidden=128,
    head_layers=2,
    batch_size=16,
    warmup_steps=10,
    lr=1e-3,
    checkpoint_every=1000,
    ema_decay=0.9,
)
#: and a ViT of one layer for the image configs
TINY_VIT = dict(vit_hidden=32, vit_layers=1, vit_heads=2, vit_mlp=32)


def read_episodes(path):
    """Every complete episode of the store at ``path``, in order, with its camera frames."""
    from kstar.data.store import EpisodeStore

    store = EpisodeStore.open(path)
    return [store.read(n) for n in store.episode_names()]


def plain_spec(**fields):
    """A :class:`~kstar.data.spec.DataSpec` with the paper's PerAct2 keyframes (no merge, every step a sample)
    unless told otherwise: what the data tests below were written against."""
    from kstar.data.spec import PERACT2_KEYFRAMES, DataSpec

    return DataSpec(**{**PERACT2_KEYFRAMES, **fields})
