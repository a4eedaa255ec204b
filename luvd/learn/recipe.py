"""The training recipe's defaults, in one place that does not import torch.

``luvd train``'s flags, :class:`luvd.learn.train.TrainConfig` and
:class:`luvd.learn.data.Augment` read them, so the three cannot drift
apart, and the CLI shows its defaults without loading torch.

Why these values, measured with the README's recipe (500 demo pairs, a
14-minute budget, the 200-scene test set) on a 2-core AVX2 CPU, which
trains in fp32:

- The step's cost is its convolutions, which grow with the square of the
  width. A U-Net of base 8 takes 0.58 s for what base 16 does in 1.93 s,
  and in the same minutes it learns more (towel 0.92 against 0.72).
- The hard classes are thin: needles 1.3-2.2 px wide at 640x360, cables
  about 3 px. Small crops centred on them teach more per step than large
  crops that are mostly table. 56 crops of 96 px hold the pixels of 8
  crops of 256. With 85 % of crops centred on a thin part, needles went
  from 0.56 to 0.68 and cables from 0.68 to 0.74 in the same time (128 px
  crops, 75 % centred: 0.66 and 0.72). The towel, which uniform crops
  serve, paid for it: 0.89, against 0.94 with the 128 px crops.
- Seven crops per pair make an epoch as long as before (52 steps on 416
  pairs), so validation keeps costing a few percent of the run.
"""

from __future__ import annotations

from typing import Final

#: U-Net channels at full resolution; they double at every level.
BASE: Final = 8
#: U-Net levels (halvings).
DEPTH: Final = 4
#: Training crop side, in native pixels.
CROP_PX: Final = 96
#: Crops per optimizer step.
BATCH: Final = 56
#: Crops of each pair per epoch.
REPEATS: Final = 7
#: Peak AdamW learning rate.
LR: Final = 3e-3
#: The fraction of crops centred on a pixel of a thin class (or a keypoint).
FOCUS: Final = 0.85
