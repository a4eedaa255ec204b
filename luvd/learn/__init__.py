"""Learning from LUV labels: the network, training, evaluation and prediction.

Everything here but the command line (``commands``) and the recipe's defaults
(``recipe``) imports torch, which comes with the optional ``luvd[train]``
extra; the daemon, the labeller and the storage writer never import this
package, so a rig without torch runs them all.
"""
