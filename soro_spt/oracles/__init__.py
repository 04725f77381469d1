"""Reference implementations, apart from the fast path: they check it.

- :mod:`soro_spt.oracles.matrix_form`: the model's integrals with full Jacobians
  (``dynamics_terms``: ``M, C1, C2, D, K, Y, Q_g, Q_tip, s``);
- :mod:`soro_spt.oracles.lagrangian`: an independent Lagrangian derivation
  (matrix exponentials, autodiff energies), sharing no code with the library;
- :mod:`soro_spt.oracles.tendon_rod`: the continuum Cosserat rod with tendons
  (Rucker & Webster, IEEE T-RO 2011), statics by multiple shooting, for the PCS
  tendon statics' convergence (``tendon_rod_statics``, ``Tendon``, ``sample``,
  ``strains_at``);
- :mod:`soro_spt.oracles.validation`: the validation studies of the PCS core against
  these references, Timoshenko and the elastica (``quadrature_study``, ``paper_claim``,
  ``cantilever_table``, ``energy_drift``, ``large_deflection_table``).
"""

from . import lagrangian as lagrangian
from . import matrix_form as matrix_form
from .matrix_form import DynamicsTerms as DynamicsTerms
from .matrix_form import dynamics_terms as dynamics_terms
from . import tendon_rod as tendon_rod
from .tendon_rod import Tendon as Tendon
from .tendon_rod import TendonRodSolution as TendonRodSolution
from .tendon_rod import tendon_rod_statics as tendon_rod_statics
from . import validation as validation
