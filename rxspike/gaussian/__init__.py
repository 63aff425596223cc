"""The Gaussian message type used on every edge of an rxspike factor graph.

A :class:`Gaussian` is an immutable multivariate Gaussian function of ``x`` (shape ``(d,)``; a
scalar variable has ``d = 1``). It stores the *moment form* (mean ``m`` ``(d,)``, covariance ``V``
``(d, d)``), the *canonical form* (weighted mean ``xi = W m`` ``(d,)``, precision ``W``
``(d, d)``), or both; the missing form is computed on first use (through the Cholesky factor of
the diagonally scaled matrix, its eigen-decomposition where that cannot decide the rank, or a
2x2 closed form, symmetrised) and cached. ``native_form`` tells which form the message was built
in.

Which forms exist
    * ``Gaussian.point(v)``: a point mass (zero covariance). No canonical form.
    * a moment form with singular covariance: a degenerate Gaussian. No canonical form.
    * ``Gaussian.flat(d)``: zero precision, the identity of the product. No moment form.
    * a canonical form with singular PSD precision: *partly flat*. No moment form.
    * a canonical form with a negative precision eigenvalue: *improper*. No moment form.
    Asking for a form that does not exist raises :class:`~rxspike.errors.MessageError`;
    ``has_moments`` / ``has_canonical`` tell without raising. "Singular" is decided from the
    information present (rank-revealing): a ``(d, d)`` matrix whose diagonally scaled smallest
    eigenvalue is at most :func:`rxspike.linalg.rank_tol` ``(d) = 4 d eps`` times the largest
    cannot be told from a singular one in float64 and is never inverted; above it the inverse
    carries a relative error of about ``d kappa eps``.

Improper-message policy
    * Division ``a / b`` is exact in canonical form (``xi_a - xi_b``, ``W_a - W_b``) and may be
      improper (a negative precision eigenvalue), as in sum-product backward rules that divide a
      marginal by a forward message. No check or projection is applied.
    * ``is_proper`` exposes it (no precision eigenvalue below ``-PSD_TOL`` after diagonal scaling;
      flat, point and moment-form messages are proper); ``is_normalizable`` tells whether the
      message is a probability distribution (a moment form exists).
    * ``project_proper()`` is the *explicit* projection: negative precision eigenvalues are clipped
      to zero (those directions become flat).
    * The product of an improper message with anything is allowed (natural parameters add) and is
      not checked. The result is checked only when a moment form is requested (``mean``, ``cov``,
      ``sample``, ``logpdf``...): then :class:`MessageError` if it is not normalisable.

Product rules (``a * b`` = equality-node rule), chosen by the forms available:
    flat * x = x; point * x = the point (two different points: MessageError); a message built in
    moment form ``(m1, V1)`` (its canonical form not made yet) times one built in canonical form
    ``(xi2, W2)``, PSD, uses the square-root update of :func:`_product_moments_canonical`, in
    moment form, when converting ``V1`` would lose more (a nearly singular ``V1``: the Kalman
    filter's update with almost no process noise) and for every singular ``V1``; otherwise, if
    both messages have a canonical form, natural parameters add (two regular moment forms also
    get their moments at once, the mean anchored per component at the more precise factor's
    mean, :func:`_product_moment_pair`); a degenerate moment form times
    an improper canonical one uses the square-root Kalman form ``V = F (I + F^T W2 F)^-1 F^T``
    (``V1 = F F^T``); two degenerate moment forms use a joint diagonalisation of ``V1`` and
    ``V2`` whitened by ``V1 + V2``. Every result is PSD by construction; a result that overflows
    float64 raises MessageError.

Input contract (every constructor): complex, ragged or non-numeric input and wrong shapes (a 1-D
covariance included; a scalar is accepted for ``d = 1``) raise MessageError. Validation
(``validate=True``, the default): finite values; symmetric within
``|A_ij - A_ji| <= SYMMETRY_RTOL sqrt(|A_ii A_jj|)`` (``SYMMETRY_RTOL max|A|`` where a diagonal
entry is zero); PSD: a zero variance has a zero row and the smallest eigenvalue of the
diagonally scaled ``A`` is ``>= -PSD_TOL`` (``eigvalsh``). Each failure
raises MessageError naming the check. ``validate=False`` (for rules whose inputs are already
valid) only symmetrises and checks finiteness with one reduction; it takes ownership of the
arrays passed in (they are made read-only, not copied).
"""

from rxspike.gaussian.forms import Gaussian
from rxspike.gaussian.validation import POINT_RTOL, PSD_TOL, SYMMETRY_RTOL

__all__ = [
    "POINT_RTOL",
    "PSD_TOL",
    "SYMMETRY_RTOL",
    "Gaussian",
]
