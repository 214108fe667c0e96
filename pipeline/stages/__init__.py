"""Thin stages: read config, call the library, write one artifact folder.

`STAGES` lists them in pipeline order; `pipeline.cache.Pipeline` runs them.
"""

from pipeline.stages import (choices, evaluate, figures, headroom, maps, select, shipped, tables,
                             train)

STAGES = {st.name: st for st in (maps.STAGE, train.STAGE, select.STAGE, shipped.STAGE,
                                 evaluate.STAGE, tables.STAGE, headroom.STAGE, choices.STAGE,
                                 figures.STAGE)}
