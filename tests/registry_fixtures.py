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
