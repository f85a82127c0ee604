//! The forward's working memory: recycled vectors ([`Buffers`]) and the zero-padded
//! channel-last sequences the layers pass on ([`Seq`]).

/// Reusable buffers: `zeros` hands out a recycled vector when there is one, so repeated
/// forwards of the same shape stop allocating.
#[derive(Debug, Default)]
pub(super) struct Buffers {
    free: Vec<Vec<f32>>,
}

impl Buffers {
    pub(super) fn zeros(&mut self, n: usize) -> Vec<f32> {
        let mut v = self.free.pop().unwrap_or_default();
        v.clear();
        v.resize(n, 0.0);
        v
    }

    pub(super) fn recycle(&mut self, v: Vec<f32>) {
        self.free.push(v);
    }
}

/// A batch of channel-last sequences `[B, pad + T + pad, C]` whose `pad` rows around each
/// sample are zero.
#[derive(Debug)]
pub(super) struct Seq {
    pub(super) data: Vec<f32>,
    pub(super) batch: usize,
    pub(super) len: usize,
    pub(super) channels: usize,
    pub(super) pad: usize,
}

impl Seq {
    pub(super) fn zeros(
        bufs: &mut Buffers,
        batch: usize,
        len: usize,
        channels: usize,
        pad: usize,
    ) -> Self {
        Self {
            data: bufs.zeros(batch * (len + 2 * pad) * channels),
            batch,
            len,
            channels,
            pad,
        }
    }

    /// Rows per sample, padding included.
    pub(super) fn stride(&self) -> usize {
        self.len + 2 * self.pad
    }

    /// The `T × C` values of sample `b`.
    pub(super) fn sample(&self, b: usize) -> &[f32] {
        let start = (b * self.stride() + self.pad) * self.channels;
        &self.data[start..start + self.len * self.channels]
    }

    pub(super) fn sample_mut(&mut self, b: usize) -> &mut [f32] {
        let start = (b * self.stride() + self.pad) * self.channels;
        &mut self.data[start..start + self.len * self.channels]
    }
}
