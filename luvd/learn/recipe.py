"""The training recipe's defaults, in one place that does not import torch.

``luvd train``'s flags, :class:`luvd.learn.train.TrainConfig`,
:class:`luvd.learn.data.Augment` and :mod:`luvd.learn.losses` read them,
so they cannot drift apart, and the CLI shows its defaults without
loading torch.

Why these values, measured with the README's recipe (500 demo pairs, a
14-minute budget, the 200-scene test set) on a 2-core AVX2 CPU, which
trains in fp32:

- The step's cost is its convolutions, which grow with the square of the
  width. A U-Net of base 8 takes 0.58 s for what base 16 does in 1.93 s,
  and in the same minutes it learns more (towel 0.92 against 0.72).
- The hard classes are thin: needles 1.3-2.2 px wide at 640x360, cables
  about 3 px. Small crops centred on them teach more per step than large
  crops that are mostly table. 32 crops of 128 px hold the pixels of 8
  crops of 256; with three in four centred on a thin part, needles went
  from 0.56 to 0.66 and cables from 0.68 to 0.72 in the same time, and
  the towel from 0.92 to 0.94.
- Smaller crops, more of them centred (96 px, 85 %), gained another 0.01
  to 0.02 on cables and needles on two datasets, but cost the towel, which
  uniform crops serve, 0.06 to 0.07 (0.85 and 0.89 against 0.92 and 0.94).
- Four crops per pair make an epoch as long as before (52 steps on 416
  pairs), so validation keeps costing a few percent of the run.
"""

from __future__ import annotations

from typing import Final

#: U-Net channels at full resolution; they double at every level.
BASE: Final = 8
#: U-Net levels (halvings).
DEPTH: Final = 4
#: Training crop side, in native pixels.
CROP_PX: Final = 128
#: Crops per optimizer step.
BATCH: Final = 32
#: Crops of each pair per epoch.
REPEATS: Final = 4
#: Peak AdamW learning rate.
LR: Final = 3e-3
#: The fraction of crops centred on a pixel of a thin class (or a keypoint).
FOCUS: Final = 0.75
#: The weight of the mask loss's BCE term beside Dice. BCE's gradient
#: grows with the number of pixels a model is unsure of, and a towel covers
#: a quarter of a frame: at weight 1 its BCE outweighed the other classes'
#: whole loss in the shared layers, and a model that learnt towels beside
#: cables and needles scored 0.73 and 0.39 on them (0.88 and 0.75 without
#: the towel, same data and steps). Dice weighs every class alike; at 0.03
#: BCE still keeps early training off the all-background answer.
BCE_WEIGHT: Final = 0.03
#: Epochs of a run given neither ``--epochs`` nor ``--minutes``.
EPOCHS: Final = 30
