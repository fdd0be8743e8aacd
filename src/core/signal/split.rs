//! Split complex vectors: a complex vector held as its real and imaginary parts, so that loops
//! over it are element-wise arithmetic on plain `f32` runs, which the compiler vectorises
//! (interleaved `Complex32` needs a shuffle for every complex product).

use num_complex::Complex32;

#[derive(Debug, Clone, PartialEq)]
pub struct SplitComplex {
    pub re: Vec<f32>,
    pub im: Vec<f32>,
}

impl SplitComplex {
    pub fn zeros(len: usize) -> SplitComplex {
        SplitComplex {
            re: vec![0.0; len],
            im: vec![0.0; len],
        }
    }

    pub fn len(&self) -> usize {
        self.re.len()
    }

    pub fn is_empty(&self) -> bool {
        self.re.is_empty()
    }

    pub fn fill_zero(&mut self) {
        self.re.fill(0.0);
        self.im.fill(0.0);
    }

    /// Element `i`, zero beyond the end.
    pub fn at(&self, i: usize) -> Complex32 {
        match (self.re.get(i), self.im.get(i)) {
            (Some(&re), Some(&im)) => Complex32::new(re, im),
            _ => Complex32::new(0.0, 0.0),
        }
    }
}

impl FromIterator<Complex32> for SplitComplex {
    fn from_iter<I: IntoIterator<Item = Complex32>>(values: I) -> SplitComplex {
        let (re, im) = values.into_iter().map(|v| (v.re, v.im)).unzip();
        SplitComplex { re, im }
    }
}
