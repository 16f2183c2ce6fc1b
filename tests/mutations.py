"""The edits of ``protocol.mutation`` as a hypothesis strategy, for fuzzing decoders.

Core object: ``MUTATIONS`` (a strategy of up to four edits, for
``protocol.mutation.mutate``).
"""

from hypothesis import strategies as st

from protocol.mutation import EDITS, MAX_POSITION

MUTATIONS = st.lists(
    st.tuples(st.sampled_from(EDITS), st.integers(0, MAX_POSITION), st.integers(0, 255)),
    min_size=1,
    max_size=4,
)
