//! Image fidelity: peak signal-to-noise ratio between a decoded frame and its source.

use stellar_data::Image;

/// PSNR in dB of `a` against `b` over every byte (8-bit peak 255); `f64::INFINITY` for identical
/// images, `f64::NAN` when the shapes differ. Lossy video at LeRobot's CRF 30 lands around
/// 35-45 dB on smooth content; the tests ask for at least 30.
pub fn psnr(a: &Image, b: &Image) -> f64 {
    if a.shape() != b.shape() || a.data().is_empty() {
        return f64::NAN;
    }
    let se: f64 = a
        .data()
        .iter()
        .zip(b.data())
        .map(|(&x, &y)| {
            let d = f64::from(x) - f64::from(y);
            d * d
        })
        .sum();
    let mse = se / a.data().len() as f64;
    if mse == 0.0 {
        f64::INFINITY
    } else {
        10.0 * (255.0 * 255.0 / mse).log10()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn psnr_of_a_known_error() -> stellar_data::Result<()> {
        let a = Image::new(1, 2, 3, vec![0, 0, 0, 0, 0, 0])?;
        let b = Image::new(1, 2, 3, vec![0, 0, 0, 0, 0, 6])?;
        // MSE = 36 / 6 = 6.
        let want = 10.0 * (255.0f64 * 255.0 / 6.0).log10();
        assert!((psnr(&a, &b) - want).abs() < 1e-12);
        assert_eq!(psnr(&a, &a), f64::INFINITY);
        assert!(psnr(&a, &Image::new(2, 1, 3, vec![0; 6])?).is_nan());
        Ok(())
    }
}
