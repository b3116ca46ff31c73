# fulcrum_msgs/msg/BiopsyEvent: one biopsy core, published on /biopsy/events.
#
# Stamped at the instant the core is taken (robot clock, same time base as the probe pose).
builtin_interfaces/Time stamp
# One of the 12 systematic labels RBL RBM RML RMM RAL RAM LBL LBM LML LMM LAL LAM
# (side R/L, zone B/M/A base/mid/apex, L/M lateral/medial), or a targeted label T1, T2, ...
string site
