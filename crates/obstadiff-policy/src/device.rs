//! Where training runs (`train.device`, `act_train.device`): burn's flex CPU backend by
//! default, or a GPU through burn's CUDA or wgpu backend in a build with the `cuda` or
//! `wgpu` cargo feature. The trainers draw the initial weights on the CPU whatever the
//! device, so `policy.seed` gives the same starting weights everywhere. Inference (the
//! runtime, `eval`) always runs on the CPU: the robot's computer.

use std::fmt;
use std::str::FromStr;

use burn::tensor::{Device, Tensor, TensorData};
use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};

/// A training device, written `"cpu"`, `"cuda"` (GPU 0), `"cuda:N"` or `"wgpu"` (wgpu's
/// default adapter: Vulkan, Metal or DirectX 12).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(try_from = "String", into = "String")]
pub enum TrainDevice {
    #[default]
    Cpu,
    Cuda(usize),
    Wgpu,
}

impl TrainDevice {
    /// An error naming the cargo feature where this build lacks the device's backend: the
    /// config checks call it, so a run stops before it reads any data.
    pub fn check_compiled(self) -> Result<()> {
        match self {
            TrainDevice::Cuda(_) if !cfg!(feature = "cuda") => Err(missing_feature(self, "cuda")),
            TrainDevice::Wgpu if !cfg!(feature = "wgpu") => Err(missing_feature(self, "wgpu")),
            _ => Ok(()),
        }
    }

    /// The burn device (without autodiff), checked with one small tensor: a build without
    /// the backend's feature, or a machine where the backend finds no device, is an error
    /// that says so instead of a panic inside the first training step.
    pub fn open(self) -> Result<Device> {
        self.check_compiled()?;
        let device = match self {
            TrainDevice::Cpu => return Ok(Device::flex()),
            TrainDevice::Cuda(index) => cuda(index),
            TrainDevice::Wgpu => wgpu(),
        };
        let probe = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
            Tensor::<1>::from_data(TensorData::new(vec![1.0f32, 2.0], [2]), &device)
                .sum()
                .into_scalar::<f32>()
        }));
        match probe {
            Ok(3.0) => Ok(device),
            Ok(v) => Err(Error::Config(format!(
                "device {self}: a test sum gave {v} instead of 3"
            ))),
            Err(_) => Err(Error::Config(format!(
                "device {self}: the backend found no usable device (its message is above)"
            ))),
        }
    }
}

#[cfg(feature = "cuda")]
fn cuda(index: usize) -> Device {
    Device::cuda(index)
}

#[cfg(not(feature = "cuda"))]
fn cuda(_: usize) -> Device {
    unreachable!("check_compiled refuses cuda without the feature")
}

#[cfg(feature = "wgpu")]
fn wgpu() -> Device {
    Device::wgpu(burn::tensor::DeviceKind::DefaultDevice)
}

#[cfg(not(feature = "wgpu"))]
fn wgpu() -> Device {
    unreachable!("check_compiled refuses wgpu without the feature")
}

fn missing_feature(device: TrainDevice, feature: &str) -> Error {
    Error::Config(format!(
        "device \"{device}\": this build has no {feature} backend; build with \
         `cargo build --release --features {feature}`"
    ))
}

impl fmt::Display for TrainDevice {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            TrainDevice::Cpu => f.write_str("cpu"),
            TrainDevice::Cuda(0) => f.write_str("cuda"),
            TrainDevice::Cuda(i) => write!(f, "cuda:{i}"),
            TrainDevice::Wgpu => f.write_str("wgpu"),
        }
    }
}

impl FromStr for TrainDevice {
    type Err = Error;

    fn from_str(s: &str) -> Result<Self> {
        let bad = || {
            Error::Config(format!(
                "device \"{s}\": expected \"cpu\", \"cuda\", \"cuda:N\" or \"wgpu\""
            ))
        };
        match s {
            "cpu" => Ok(TrainDevice::Cpu),
            "cuda" => Ok(TrainDevice::Cuda(0)),
            "wgpu" => Ok(TrainDevice::Wgpu),
            _ => s
                .strip_prefix("cuda:")
                .and_then(|i| i.parse().ok())
                .map(TrainDevice::Cuda)
                .ok_or_else(bad),
        }
    }
}

impl TryFrom<String> for TrainDevice {
    type Error = Error;

    fn try_from(s: String) -> Result<Self> {
        s.parse()
    }
}

impl From<TrainDevice> for String {
    fn from(d: TrainDevice) -> String {
        d.to_string()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn devices_parse_print_and_name_what_is_missing() {
        for (text, device) in [
            ("cpu", TrainDevice::Cpu),
            ("cuda", TrainDevice::Cuda(0)),
            ("cuda:2", TrainDevice::Cuda(2)),
            ("wgpu", TrainDevice::Wgpu),
        ] {
            assert_eq!(text.parse::<TrainDevice>().unwrap(), device);
            assert_eq!(device.to_string(), text);
        }
        assert_eq!(
            "cuda:0".parse::<TrainDevice>().unwrap(),
            TrainDevice::Cuda(0)
        );
        for bad in ["gpu", "cuda:", "cuda:x", "CPU", ""] {
            let e = bad.parse::<TrainDevice>().unwrap_err().to_string();
            assert!(e.contains("expected \"cpu\""), "{bad}: {e}");
        }
        assert_eq!(TrainDevice::Cpu.open().unwrap(), Device::flex());
        #[cfg(not(feature = "cuda"))]
        for e in [
            TrainDevice::Cuda(1).check_compiled().unwrap_err(),
            TrainDevice::Cuda(0).open().unwrap_err(),
        ] {
            assert!(e.to_string().contains("--features cuda"), "{e}");
        }
        #[cfg(not(feature = "wgpu"))]
        for e in [
            TrainDevice::Wgpu.check_compiled().unwrap_err(),
            TrainDevice::Wgpu.open().unwrap_err(),
        ] {
            assert!(e.to_string().contains("--features wgpu"), "{e}");
        }
        assert!(TrainDevice::Cpu.check_compiled().is_ok());
    }
}
