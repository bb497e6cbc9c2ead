"""Full quadratic response-surface model on coded factors, with a Design-Expert style ANOVA.

Terms are named A, B, …, A:B, A^2 (letters in factor order, skipping I as Design-Expert does).
Term sums of squares are partial (type III) — equal to statsmodels `anova_lm(typ=3)` because every term
has 1 df.
Weighted least squares when rows are averages of replicates (weight = number of replicates).
"""

from __future__ import annotations

import itertools
import string

import numpy as np
import pandas as pd
from scipy import stats

from calib.errors import UserError

LETTERS = [c for c in string.ascii_uppercase if c != "I"]


def factor_letters(factors: list[str]) -> dict[str, str]:
    """Letter → factor name, in order (A, B, …; I skipped)."""
    if len(factors) > len(LETTERS):
        raise UserError(f"--factors: at most {len(LETTERS)} factors, got {len(factors)}")
    return dict(zip(LETTERS, factors))


def quadratic_terms(k: int) -> list[tuple[str, tuple[int, ...]]]:
    """(name, factor indices) for A…, A:B…, A^2… — Design-Expert order; the intercept is not listed."""
    L = LETTERS[:k]
    lin = [(L[i], (i,)) for i in range(k)]
    inter = [(f"{L[i]}:{L[j]}", (i, j)) for i, j in itertools.combinations(range(k), 2)]
    sq = [(f"{L[i]}^2", (i, i)) for i in range(k)]
    return lin + inter + sq


def n_params(k: int) -> int:
    """Parameters of the full quadratic in k factors, intercept included: (k+1)(k+2)/2."""
    return (k + 1) * (k + 2) // 2


class QuadraticRSM:
    """Full quadratic RSM: `QuadraticRSM(factors).fit(X_coded, y, weights)`, then predict / anova /
    summary_dict."""

    def __init__(self, factors: list[str]):
        self.factors = list(factors)
        self.letters = factor_letters(self.factors)
        self.terms = quadratic_terms(len(self.factors))
        self.term_names = ["Intercept"] + [t for t, _ in self.terms]

    # ---------------------------------------------------------------- fitting
    def _matrix(self, X) -> np.ndarray:
        if isinstance(X, pd.DataFrame):
            missing = [f for f in self.factors if f not in X.columns]
            if missing:
                raise UserError(
                    f"factor column(s) {', '.join(missing)} missing; "
                    f"columns are {', '.join(map(str, X.columns))}"
                )
            Z = X[self.factors].to_numpy(float)
        else:
            Z = np.atleast_2d(np.asarray(X, float))
        cols = [np.ones(len(Z))] + [
            Z[:, idx[0]] if len(idx) == 1 else Z[:, idx[0]] * Z[:, idx[1]] for _, idx in self.terms
        ]
        return np.column_stack(cols)

    def fit(self, X, y, weights=None) -> QuadraticRSM:
        """Weighted least squares on coded factors; weights = replicate counts (None = all 1)."""
        M = self._matrix(X)
        y = np.asarray(y, float).ravel()
        n, p = M.shape
        if len(y) != n:
            raise UserError(f"response has {len(y)} values for {n} design rows")
        if not np.isfinite(y).all() or not np.isfinite(M).all():
            raise UserError(
                "response or factor columns contain missing/non-numeric values; drop or re-run those rows"
            )
        if n < p + 1:
            raise UserError(
                f"too few rows to fit the quadratic in {len(self.factors)} factors: "
                f"{n} given, at least {p + 1} needed ({p} coefficients + 1 residual df)"
            )
        if np.linalg.matrix_rank(M) < p:
            raise UserError(
                f"the design cannot estimate the full quadratic in {len(self.factors)} factors "
                "(need ≥3 levels per factor and enough distinct points, e.g. a CCD)"
            )
        w = np.ones(n) if weights is None else np.asarray(weights, float).ravel()
        if len(w) != n or (w <= 0).any():
            raise UserError("weights must be positive, one per row")
        self.X_, self.M_, self.y_, self.w_ = M[:, 1:], M, y, w
        Mw = M * w[:, None]
        self.xtwx_inv_ = np.linalg.inv(M.T @ Mw)
        self.coef_ = self.xtwx_inv_ @ (Mw.T @ y)
        self.fitted_ = M @ self.coef_
        self.resid_ = y - self.fitted_
        self.n_, self.p_ = n, p
        self.df_resid_ = n - p
        self.sse_ = float(np.sum(w * self.resid_**2))
        self.mse_ = self.sse_ / self.df_resid_
        self.leverage_ = w * np.einsum("ij,jk,ik->i", M, self.xtwx_inv_, M)
        ybar = np.sum(w * y) / np.sum(w)
        self.ymean_ = float(ybar)
        self.sst_ = float(np.sum(w * (y - ybar) ** 2))
        self._design_points = M[:, 1 : 1 + len(self.factors)]
        return self

    # ---------------------------------------------------------------- prediction
    def predict(self, X) -> np.ndarray:
        """Predicted response at coded points."""
        return self._matrix(X) @ self.coef_

    def gradient(self, x) -> np.ndarray:
        """∂ŷ/∂x at a coded point (1-D) or at many points (2-D, one row each)."""
        x = np.asarray(x, float)
        X = np.atleast_2d(x)
        g = np.zeros_like(X)
        for name, idx in self.terms:
            b = self.coef_[self.term_names.index(name)]
            if len(idx) == 1:
                g[:, idx[0]] += b
            elif idx[0] == idx[1]:
                g[:, idx[0]] += 2 * b * X[:, idx[0]]
            else:
                g[:, idx[0]] += b * X[:, idx[1]]
                g[:, idx[1]] += b * X[:, idx[0]]
        return g if x.ndim == 2 else g[0]

    def predict_interval(self, X, alpha: float = 0.05) -> pd.DataFrame:
        """Prediction interval for one new (weight 1) run: ŷ ± t(1−α/2, df)·√(MSE(1 + x(XᵀWX)⁻¹xᵀ))."""
        M = self._matrix(X)
        mean = M @ self.coef_
        se_fit = np.sqrt(self.mse_ * np.einsum("ij,jk,ik->i", M, self.xtwx_inv_, M))
        se_pred = np.sqrt(self.mse_ + se_fit**2)
        t = stats.t.ppf(1 - alpha / 2, self.df_resid_)
        return pd.DataFrame(
            {
                "mean": mean,
                "se_fit": se_fit,
                "se_pred": se_pred,
                "lower": mean - t * se_pred,
                "upper": mean + t * se_pred,
            }
        )

    # ---------------------------------------------------------------- statistics
    @property
    def coefficients(self) -> dict[str, float]:
        """Coded coefficients by term name (Intercept, A, …, A:B, …, A^2, …)."""
        return dict(zip(self.term_names, map(float, self.coef_)))

    def bse(self) -> np.ndarray:
        """Standard errors of the coded coefficients."""
        return np.sqrt(self.mse_ * np.diag(self.xtwx_inv_))

    def pure_error(self) -> tuple[float, int]:
        """(SS, df) of pure error from rows with identical coded settings (weighted within-group scatter)."""
        keys = pd.Series([tuple(r) for r in np.round(self._design_points, 9)])
        ss, df = 0.0, 0
        for _, idx in keys.groupby(keys).groups.items():
            idx = np.asarray(idx)
            if len(idx) < 2:
                continue
            w, y = self.w_[idx], self.y_[idx]
            m = np.sum(w * y) / np.sum(w)
            ss += float(np.sum(w * (y - m) ** 2))
            df += len(idx) - 1
        return ss, df

    def press(self) -> float:
        """PRESS = Σ w (e/(1−h))²."""
        return float(np.sum(self.w_ * (self.resid_ / (1 - self.leverage_)) ** 2))

    def anova(self) -> pd.DataFrame:
        """Design-Expert ANOVA: Model, each term (type III partial SS), Residual, Lack of Fit, Pure Error,
        Cor Total."""
        rows = []
        ssm = self.sst_ - self.sse_
        dfm = self.p_ - 1
        rows.append(("Model", ssm, dfm))
        ss_terms = self.coef_[1:] ** 2 / np.diag(self.xtwx_inv_)[1:]
        rows += [(name, float(ss), 1) for (name, _), ss in zip(self.terms, ss_terms)]
        rows.append(("Residual", self.sse_, self.df_resid_))
        ss_pe, df_pe = self.pure_error()
        df_lof = self.df_resid_ - df_pe
        if df_pe > 0 and df_lof > 0:
            rows.append(("Lack of Fit", self.sse_ - ss_pe, df_lof))
            rows.append(("Pure Error", ss_pe, df_pe))
        rows.append(("Cor Total", self.sst_, self.n_ - 1))
        tab = pd.DataFrame(
            rows,
            columns=[
                "source",
                "sum_sq",
                "df",
            ],
        ).set_index("source")
        tab["mean_sq"] = tab["sum_sq"] / tab["df"]
        tab["F"] = np.nan
        tab["p"] = np.nan
        effect_rows = ["Model"] + [t for t, _ in self.terms]
        tab.loc[effect_rows, "F"] = tab.loc[effect_rows, "mean_sq"] / self.mse_
        tab.loc[effect_rows, "p"] = stats.f.sf(
            tab.loc[effect_rows, "F"], tab.loc[effect_rows, "df"], self.df_resid_
        )
        if "Lack of Fit" in tab.index:
            F = tab.loc["Lack of Fit", "mean_sq"] / tab.loc["Pure Error", "mean_sq"]
            tab.loc["Lack of Fit", "F"] = F
            tab.loc["Lack of Fit", "p"] = stats.f.sf(F, df_lof, df_pe)
        tab["df"] = tab["df"].astype(int)
        return tab

    def fit_statistics(self) -> dict[str, float]:
        """R², adjusted R², predicted R² (PRESS), adequate precision, CV %, std dev, mean."""
        n, p = self.n_, self.p_
        r2 = 1 - self.sse_ / self.sst_
        adj = 1 - (self.sse_ / self.df_resid_) / (self.sst_ / (n - 1))
        press = self.press()
        sd = np.sqrt(self.mse_)
        v_mean = p * self.mse_ / n
        adeq = (self.fitted_.max() - self.fitted_.min()) / np.sqrt(v_mean)
        return {
            "r2": float(r2),
            "adj_r2": float(adj),
            "pred_r2": float(1 - press / self.sst_),
            "press": press,
            "adeq_precision": float(adeq),
            "std_dev": float(sd),
            "mean": self.ymean_,
            "cv_pct": float(100 * sd / self.ymean_) if self.ymean_ else float("nan"),
        }

    # ---------------------------------------------------------------- equations
    def coded_equation(self, response: str = "y", digits: int = 4) -> str:
        """'y = b0 + bA*A + … + bAB*A*B + … + bAA*A^2' in coded factors."""
        return _equation(response, self.coefficients, digits, lambda t: t.replace(":", "*"))

    def actual_coefficients(self, ranges: dict[str, tuple[float, float]]) -> dict[str, float]:
        """Coefficients in actual units, keyed 'Intercept', name, 'name1:name2', 'name^2'."""
        k = len(self.factors)
        mid = np.array([(ranges[f][0] + ranges[f][1]) / 2 for f in self.factors])
        half = np.array([(ranges[f][1] - ranges[f][0]) / 2 for f in self.factors])
        b = self.coefficients
        c0 = b["Intercept"]
        lin, sq, inter = np.zeros(k), np.zeros(k), {}
        for name, idx in self.terms:
            v = b[name]
            if len(idx) == 1:
                i = idx[0]
                lin[i] += v / half[i]
                c0 -= v * mid[i] / half[i]
            elif idx[0] == idx[1]:
                i = idx[0]
                sq[i] += v / half[i] ** 2
                lin[i] -= 2 * v * mid[i] / half[i] ** 2
                c0 += v * mid[i] ** 2 / half[i] ** 2
            else:
                i, j = idx
                s = v / (half[i] * half[j])
                inter[(i, j)] = s
                lin[i] -= s * mid[j]
                lin[j] -= s * mid[i]
                c0 += s * mid[i] * mid[j]
        F = self.factors
        out = {"Intercept": float(c0)}
        out.update({F[i]: float(lin[i]) for i in range(k)})
        out.update({f"{F[i]}:{F[j]}": float(v) for (i, j), v in inter.items()})
        out.update({f"{F[i]}^2": float(sq[i]) for i in range(k)})
        return out

    def actual_equation(
        self, ranges: dict[str, tuple[float, float]], response: str = "y", digits: int = 6
    ) -> str:
        """The same model in actual units of the factors."""
        return _equation(response, self.actual_coefficients(ranges), digits, lambda t: t.replace(":", "*"))

    def summary_dict(self, ranges: dict[str, tuple[float, float]] | None = None, response: str = "y") -> dict:
        """JSON-friendly summary: coefficients, equations, fit statistics, ANOVA rows."""
        an = self.anova()
        fs = self.fit_statistics()
        d = {
            "factor_letters": self.letters,
            "coefficients": self.coefficients,
            "std_errors": dict(zip(self.term_names, map(float, self.bse()))),
            "coded_equation": self.coded_equation(response),
            **fs,
            "model_F": float(an.loc["Model", "F"]),
            "model_p": float(an.loc["Model", "p"]),
            "lack_of_fit_F": float(an.loc["Lack of Fit", "F"]) if "Lack of Fit" in an.index else None,
            "lack_of_fit_p": float(an.loc["Lack of Fit", "p"]) if "Lack of Fit" in an.index else None,
            "n": self.n_,
            "df_resid": self.df_resid_,
            "anova_typ": 3,
            "anova": {
                src: {k: (None if pd.isna(v) else float(v)) for k, v in row.items()}
                for src, row in an.iterrows()
            },
        }
        if ranges:
            d["actual_coefficients"] = self.actual_coefficients(ranges)
            d["actual_equation"] = self.actual_equation(ranges, response)
        return d


def _equation(response: str, coefs: dict[str, float], digits: int, fmt) -> str:
    parts = [f"{coefs['Intercept']:.{digits}g}"]
    for t, v in coefs.items():
        if t == "Intercept":
            continue
        sign = "-" if v < 0 else "+"
        parts.append(f"{sign} {abs(v):.{digits}g}*{fmt(t)}")
    return f"{response} = " + " ".join(parts)
