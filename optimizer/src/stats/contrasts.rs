//! Orthonormal contrast matrices that isolate one effect of a within-subjects design.
//!
//! For an effect (a set of factors), the transform is the Kronecker product, in factor order,
//! of an orthonormal contrast matrix (levels × (levels − 1), columns orthogonal to the
//! constant) for each factor in the effect and the normalised averaging vector (1/√levels in
//! every entry) for each factor outside it. Multiplying the `subjects × cells` data by it gives
//! each subject's scores on the effect's df₁ orthonormal contrasts. Because the transforms of
//! all effects and the grand mean together form an orthogonal basis of the cell space, the
//! effect and error sums of squares add up to the total, and Mauchly's W and the ε estimates
//! do not depend on which orthonormal contrasts are chosen.

use nalgebra::DMatrix;

/// Normalised Helmert contrasts: column j compares level j + 1 with the mean of levels 1..=j,
/// scaled to unit length.
pub(crate) fn orthonormal_contrasts(levels: usize) -> DMatrix<f64> {
    DMatrix::from_fn(levels, levels - 1, |row, col| {
        let j = col + 1; // this column involves levels 0..=j
        let norm = ((j * (j + 1)) as f64).sqrt();
        if row < j {
            1.0 / norm
        } else if row == j {
            -(j as f64) / norm
        } else {
            0.0
        }
    })
}

/// The `cells × df₁` transform of the effect made of the factors at `effect` (positions into
/// `level_counts`, any order).
pub(crate) fn effect_transform(level_counts: &[usize], effect: &[usize]) -> DMatrix<f64> {
    level_counts.iter().enumerate().fold(DMatrix::from_element(1, 1, 1.0), |acc, (f, &levels)| {
        let part = if effect.contains(&f) {
            orthonormal_contrasts(levels)
        } else {
            DMatrix::from_element(levels, 1, 1.0 / (levels as f64).sqrt())
        };
        acc.kronecker(&part)
    })
}

/// Every main effect and interaction of `k` factors as factor positions, in the order
/// statsmodels and SPSS list them: by order of interaction, then lexicographically by position
/// (for three factors: A, B, C, A:B, A:C, B:C, A:B:C).
pub(crate) fn all_effects(k: usize) -> Vec<Vec<usize>> {
    let mut effects = Vec::with_capacity((1 << k) - 1);
    for order in 1..=k {
        let mut combination: Vec<usize> = (0..order).collect();
        loop {
            effects.push(combination.clone());
            // Advance to the next combination in lexicographic order, or stop after the last.
            let Some(i) = (0..order).rev().find(|&i| combination[i] < k - order + i) else { break };
            combination[i] += 1;
            for j in i + 1..order {
                combination[j] = combination[j - 1] + 1;
            }
        }
    }
    effects
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn contrasts_are_orthonormal_and_sum_to_zero() {
        for levels in 2..7 {
            let c = orthonormal_contrasts(levels);
            let gram = c.transpose() * &c;
            assert!((gram - DMatrix::<f64>::identity(levels - 1, levels - 1)).amax() < 1e-14);
            for col in c.column_iter() {
                assert!(col.sum().abs() < 1e-14);
            }
        }
    }

    #[test]
    fn transforms_of_all_effects_complete_an_orthonormal_basis() {
        let counts = [2, 3, 4];
        let cells = 24;
        let mut basis = DMatrix::from_element(cells, 1, 1.0 / (cells as f64).sqrt());
        for e in all_effects(3) {
            let t = effect_transform(&counts, &e);
            let p: usize = e.iter().map(|&f| counts[f] - 1).product();
            assert_eq!(t.shape(), (cells, p));
            let mut joined = DMatrix::zeros(cells, basis.ncols() + p);
            joined.view_mut((0, 0), basis.shape()).copy_from(&basis);
            joined.view_mut((0, basis.ncols()), t.shape()).copy_from(&t);
            basis = joined;
        }
        assert_eq!(basis.ncols(), cells);
        assert!((basis.transpose() * &basis - DMatrix::<f64>::identity(cells, cells)).amax() < 1e-13);
    }

    #[test]
    fn effects_come_in_statsmodels_order() {
        assert_eq!(all_effects(1), vec![vec![0]]);
        assert_eq!(all_effects(3), vec![vec![0], vec![1], vec![2], vec![0, 1], vec![0, 2], vec![1, 2], vec![0, 1, 2]]);
        assert_eq!(all_effects(4).len(), 15);
    }
}
