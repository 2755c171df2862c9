# Static friction block–table, identified as in thesis §6.1
# The thesis reports only the result (μ_s = 0.13 for the 1.4 kg block); the individual pulls
# and their spread were not published, so readings_N is empty and mu_s_std is unknown.
block_mass: 1.4
mu_s: 0.13
mu_s_std: null
readings_N: []
date: ''
source: thesis
operator_note: 'thesis §6.1 value (μ_s = 0.13); re-identify with `lab friction-id` for a new block or table'
