"""Reference implementations, apart from the fast path: they check it.

- :mod:`soro_spt.reference.matrix_form`: the model's integrals with full Jacobians
  (``dynamics_terms``: ``M, C1, C2, D, K, Y, Q_g, Q_tip, s``);
- :mod:`soro_spt.reference.lagrangian`: an independent Lagrangian derivation
  (matrix exponentials, autodiff energies), sharing no code with the library.
"""

from . import lagrangian as lagrangian
from . import matrix_form as matrix_form
from .matrix_form import DynamicsTerms as DynamicsTerms
from .matrix_form import dynamics_terms as dynamics_terms
