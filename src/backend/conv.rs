//! 3x3 convolution, no padding, stride 1 or 2 (the pixel encoder's only conv).
use super::View;
use crate::Result;

/// Input `[n, c_in, h, w]`, weight `[c_out, c_in, 3, 3]`, bias `[c_out]`, output `[n, c_out, ho, wo]`
/// with `ho = (h - 3) / stride + 1`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Conv2dShape {
    pub n: usize,
    pub c_in: usize,
    pub h: usize,
    pub w: usize,
    pub c_out: usize,
    pub stride: usize,
}

impl Conv2dShape {
    pub fn ho(&self) -> usize {
        (self.h - 3) / self.stride + 1
    }
    pub fn wo(&self) -> usize {
        (self.w - 3) / self.stride + 1
    }
    pub fn x_len(&self) -> usize {
        self.n * self.c_in * self.h * self.w
    }
    pub fn w_len(&self) -> usize {
        self.c_out * self.c_in * 9
    }
    pub fn y_len(&self) -> usize {
        self.n * self.c_out * self.ho() * self.wo()
    }
    /// Multiply-adds of the forward pass, times two.
    pub fn flops(&self) -> f64 {
        2.0 * self.y_len() as f64 * (self.c_in * 9) as f64
    }
}

pub trait Conv2dOps {
    fn conv2d_fwd(&mut self, x: View, w: View, b: View, y: View, s: Conv2dShape) -> Result<()>;
    /// `dx (+)= conv2d_x_grad`, `dw (+)= conv2d_w_grad`, `db (+)= sum over n, h, w of dy`.
    #[allow(clippy::too_many_arguments)]
    fn conv2d_bwd(
        &mut self,
        x: View,
        w: View,
        dy: View,
        dx: Option<View>,
        dw: View,
        db: View,
        s: Conv2dShape,
        acc: bool,
    ) -> Result<()>;
}
