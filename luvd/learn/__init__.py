"""Learning from LUV labels: the network, training, evaluation and prediction.

Everything here imports torch, which comes with the optional ``luvd[train]``
extra; the daemon, the labeller and the storage writer never import this
package, so a rig without torch runs them all.
"""
