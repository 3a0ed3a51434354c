"""Plugin objects the registry tests point fake entry points at."""

import torch

from semcorr.contracts import Backbone


class GoodBackbone(Backbone):
    feature_dim, patch_size, stride = 4, 2, 2

    def forward(self, images):
        return torch.nn.functional.avg_pool2d(images.repeat(1, 2, 1, 1)[:, :4], 2)


class OtherBackbone(GoodBackbone):
    pass


class ZeroDimBackbone(GoodBackbone):
    feature_dim = 0


class NotABackbone:
    pass


def factory_of_wrong_type():
    return NotABackbone()


raise_on_import = False


# ---------------------------------------------------------------- for the backbone contract suite's own tests
class GainBackbone(GoodBackbone):
    """Features scaled by ``gain``; ``config()`` records it, as it must."""

    def __init__(self, gain: float = 1.0) -> None:
        super().__init__()
        self.gain = gain

    def forward(self, images):
        return super().forward(images) * self.gain

    def config(self):
        return {**super().config(), "gain": self.gain}


class ForgetfulGainBackbone(GainBackbone):
    """Broken: ``gain`` changes the features but ``config()`` leaves it out."""

    def config(self):
        return Backbone.config(self)


class PoolBackbone(GoodBackbone):
    """A string option, declared through ``contract_variants`` (the suite cannot guess strings)."""

    def __init__(self, pool: str = "avg", record_pool: bool = True) -> None:
        super().__init__()
        self.pool, self.record_pool = pool, record_pool

    @classmethod
    def contract_variants(cls):
        return [{"pool": "max"}]

    def forward(self, images):
        x = images.repeat(1, 2, 1, 1)[:, :4]
        pool = torch.nn.functional.max_pool2d if self.pool == "max" else torch.nn.functional.avg_pool2d
        return pool(x, 2)

    def config(self):
        return {**super().config(), "pool": self.pool} if self.record_pool else super().config()


class ForgetfulPoolBackbone(PoolBackbone):
    @classmethod
    def contract_test_kwargs(cls):
        return {"record_pool": False}


class BadVariantBackbone(PoolBackbone):
    @classmethod
    def contract_variants(cls):
        return [{"pool": "max", "no_such_argument": 1}]


class UnseededBackbone(Backbone):
    """Broken: its weights come from the global random state, so two instances differ."""

    patch_size, stride = 2, 2

    def __init__(self, feature_dim: int = 4) -> None:
        super().__init__()
        self.feature_dim = feature_dim
        self.conv = torch.nn.Conv2d(3, feature_dim, 2, stride=2)

    def forward(self, images):
        return self.conv(self.normalise(images))


class RestlessConfigBackbone(GoodBackbone):
    """Broken: ``config()`` holds the instance's id, so no two instances share a cache key."""

    def config(self):
        return {**super().config(), "instance": id(self)}
