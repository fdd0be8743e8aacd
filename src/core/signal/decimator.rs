//! Decimator: a real recording → its complex band-pass output at every D-th sample.
//!
//! Input: real samples x and complex taps g (length L, the matched filter's baseband-shifted
//! low-pass). Output: y[m] = Σ_k g[k]·x[m·D − h + k] for m in 0..ceil(len/D), x zero outside
//! the recording, h = L/2.
//!
//! How: polyphase, vectorised across outputs. With k = j·D + p the sum is
//! Σ_j Σ_p g[j·D + p]·u_p[m + j], where u_p[i] = x[i·D + p − h] is phase p of the recording.
//! A block of outputs is built by transposing its stretch of the recording into the D phases,
//! then adding each tap times a contiguous run of one phase: a multiply-add over consecutive
//! outputs, which the compiler vectorises without the horizontal sums (and, for L not a
//! multiple of the vector width, the serial remainder) of one dot product per output. The
//! multiplications are the same as the direct form's, so the ARM1176 loses nothing.
//! Every buffer is made in [`Decimator::new`].

use multiversion::{multiversion, target::selected_target};
use num_complex::Complex32;

/// Outputs computed per block: the phases of one block stay in the L1 cache.
const BLOCK: usize = 256;
/// Outputs summed together in registers.
const LANES: usize = 32;

pub struct Decimator {
    decimation: usize,
    /// Half the filter length: tap k multiplies x[m·D − half + k].
    half: usize,
    /// Taps per phase (the filter padded with zero taps to a multiple of D).
    per_phase: usize,
    /// g[j·D + p] at index p·per_phase + j.
    taps_re: Vec<f32>,
    taps_im: Vec<f32>,
    /// Phase p of the block's stretch of the recording at p·[`Decimator::stride`] ...
    phases: Vec<f32>,
}

impl Decimator {
    pub fn new(taps_re: &[f32], taps_im: &[f32], decimation: usize) -> Decimator {
        let per_phase = taps_re.len().div_ceil(decimation);
        let mut phase_re = vec![0.0; decimation * per_phase];
        let mut phase_im = vec![0.0; decimation * per_phase];
        for (k, (&re, &im)) in taps_re.iter().zip(taps_im).enumerate() {
            let (j, p) = (k / decimation, k % decimation);
            phase_re[p * per_phase + j] = re;
            phase_im[p * per_phase + j] = im;
        }
        let mut decimator = Decimator {
            decimation,
            half: taps_re.len() / 2,
            per_phase,
            taps_re: phase_re,
            taps_im: phase_im,
            phases: Vec::new(),
        };
        decimator.phases = vec![0.0; decimation * decimator.stride()];
        decimator
    }

    /// Distance between phases in `phases`: a block's run of each, and room for the last
    /// chunk of LANES outputs to read past the block's end.
    fn stride(&self) -> usize {
        BLOCK + self.per_phase + LANES
    }

    /// Σ_p Σ_j taps[p·per_phase + j]·u_p[at + j + l] for the LANES outputs l of a block.
    #[inline(always)]
    fn sum_chunk(&self, at: usize, taps: &[f32]) -> [f32; LANES] {
        let (d, j_len, stride) = (self.decimation, self.per_phase, self.stride());
        let mut sum = [0.0f32; LANES];
        for p in 0..d {
            let phase = &self.phases[p * stride + at..][..j_len - 1 + LANES];
            for (j, &g) in taps[p * j_len..][..j_len].iter().enumerate() {
                let u: &[f32; LANES] = phase[j..j + LANES].try_into().unwrap_or(&[0.0; LANES]);
                for l in 0..LANES {
                    sum[l] += g * u[l];
                }
            }
        }
        sum
    }

    /// [`Decimator::sum_chunk`] for the real and the imaginary taps at once, each term a fused
    /// multiply-add: each run of the recording is loaded once, and twice as many sums are in
    /// flight (a sum's chain of additions waits on its last). Only for CPUs with FMA (elsewhere
    /// `mul_add` is a library call) and registers for both sums (AVX2 has sixteen).
    #[inline(always)]
    fn sum_chunk_fused(&self, at: usize) -> ([f32; LANES], [f32; LANES]) {
        let (d, j_len, stride) = (self.decimation, self.per_phase, self.stride());
        let (mut re, mut im) = ([0.0f32; LANES], [0.0f32; LANES]);
        for p in 0..d {
            let phase = &self.phases[p * stride + at..][..j_len - 1 + LANES];
            let taps = self.taps_re[p * j_len..][..j_len]
                .iter()
                .zip(&self.taps_im[p * j_len..][..j_len]);
            for (j, (&g_re, &g_im)) in taps.enumerate() {
                let u: &[f32; LANES] = phase[j..j + LANES].try_into().unwrap_or(&[0.0; LANES]);
                for l in 0..LANES {
                    re[l] = g_re.mul_add(u[l], re[l]);
                    im[l] = g_im.mul_add(u[l], im[l]);
                }
            }
        }
        (re, im)
    }

    /// Writes y[0 .. out.len()] of `x` into `out`.
    pub fn run(&mut self, x: &[f32], out: &mut [Complex32]) {
        decimate(self, x, out);
    }
}

/// [`Decimator::run`], compiled also for AVX2 with FMA and chosen at run time where the CPU has
/// them (twice the vector width, both sums in one pass of fused multiply-adds; the ARM1176 and
/// other CPUs take the portable build).
#[multiversion(targets("x86_64+avx2+fma"))]
fn decimate(this: &mut Decimator, x: &[f32], out: &mut [Complex32]) {
    // Decided when compiling each version (x86_64 first: other architectures know no "fma").
    const FUSED: bool = cfg!(target_arch = "x86_64") && selected_target!().supports_feature_str("fma");
    let (d, j_len, stride) = (this.decimation, this.per_phase, this.stride());
    for (block, out) in out.chunks_mut(BLOCK).enumerate() {
        let first = block * BLOCK;
        let n = out.len();
        // u_p[first + i] = x[(first + i)·D + p − half] for i in 0..n + per_phase − 1.
        let start = (first * d) as i64 - this.half as i64;
        let span = (n + j_len - 1) * d;
        match usize::try_from(start) {
            Ok(s) if s + span <= x.len() => {
                let frames = &x[s..s + span];
                if d == 8 {
                    transpose::<8>(frames, &mut this.phases, stride);
                } else {
                    for p in 0..d {
                        let phase = &mut this.phases[p * stride..][..n + j_len - 1];
                        for (u, frame) in phase.iter_mut().zip(frames.chunks_exact(d)) {
                            *u = frame[p];
                        }
                    }
                }
            }
            // The recording's ends: zeros beyond them.
            _ => {
                for i in 0..n + j_len - 1 {
                    for p in 0..d {
                        let at = start + (i * d + p) as i64;
                        let v = usize::try_from(at).ok().and_then(|s| x.get(s)).copied();
                        this.phases[p * stride + i] = v.unwrap_or(0.0);
                    }
                }
            }
        }
        // LANES outputs at a time, their sums held in registers over every tap (with FMA both
        // sums in one pass; otherwise the real and imaginary sums in turn, so that each is one
        // vector operation per tap and fits the registers).
        for (chunk, out) in out.chunks_mut(LANES).enumerate() {
            let at = chunk * LANES;
            let (re, im) = if FUSED {
                this.sum_chunk_fused(at)
            } else {
                (this.sum_chunk(at, &this.taps_re), this.sum_chunk(at, &this.taps_im))
            };
            for (l, slot) in out.iter_mut().enumerate() {
                *slot = Complex32::new(re[l], im[l]);
            }
        }
    }
}

/// Phase p of `frames` (D samples each) to `phases[p·stride ..]`, for a D known at compile
/// time: the loop then reads whole frames and the compiler can vectorise it.
#[inline(always)]
fn transpose<const D: usize>(frames: &[f32], phases: &mut [f32], stride: usize) {
    let len = frames.len() / D;
    let mut rows = phases.chunks_exact_mut(stride);
    let rows: [&mut [f32]; D] = std::array::from_fn(|_| match rows.next() {
        Some(row) => &mut row[..len],
        None => &mut [],
    });
    for (i, frame) in frames.chunks_exact(D).enumerate() {
        let frame: &[f32; D] = frame.try_into().unwrap_or(&[0.0; D]);
        for p in 0..D {
            rows[p][i] = frame[p];
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    /// Naive oracle: the defining sum, term by term.
    fn naive(re: &[f32], im: &[f32], d: usize, x: &[f32], m: usize) -> Complex32 {
        let h = (re.len() / 2) as i64;
        (0..re.len())
            .filter_map(|k| {
                let at = (m * d) as i64 - h + k as i64;
                let v = *x.get(usize::try_from(at).ok()?)?;
                Some(Complex32::new(re[k] * v, im[k] * v))
            })
            .sum()
    }

    #[test]
    fn matches_the_defining_sum_on_seeded_random_input() {
        let mut rng = ChaCha8Rng::seed_from_u64(21);
        // Lengths that are and are not multiples of the decimation, and of the block.
        for (taps, d, len) in [
            (47usize, 8usize, 5000usize),
            (48, 8, 2048),
            (13, 3, 1000),
            (5, 1, 700),
            (9, 16, 40),
        ] {
            let re: Vec<f32> = (0..taps).map(|_| rng.gen_range(-1.0..1.0)).collect();
            let im: Vec<f32> = (0..taps).map(|_| rng.gen_range(-1.0..1.0)).collect();
            let x: Vec<f32> = (0..len).map(|_| rng.gen_range(-1.0..1.0)).collect();
            let mut decimator = Decimator::new(&re, &im, d);
            let mut out = vec![Complex32::new(9.0, 9.0); len.div_ceil(d)];
            decimator.run(&x, &mut out);
            for (m, v) in out.iter().enumerate() {
                let want = naive(&re, &im, d, &x, m);
                assert!(
                    (v - want).norm() < 1e-4,
                    "{taps} taps, D {d}, output {m}: {v} vs {want}"
                );
            }
        }
    }
}
