//! Converter from dlib's face recognition network to ONNX.
//!
//! [`convert`] reads `dlib_face_recognition_resnet_model_v1.dat` (Davis E. King's
//! ResNet face recogniser, public domain / CC0) and writes an ONNX model. It needs no
//! dependencies: it reads dlib's own serialization and writes the few protobuf messages
//! of ONNX by hand.
//!
//! # The network
//!
//! The file holds `anet_type` from dlib's `examples/dnn_face_recognition_ex.cpp`:
//!
//! ```text
//! block<N,stride>  = affine<con<N,3,3,1,1,relu<affine<con<N,3,3,stride,stride,SUBNET>>>>>
//! ares<N>          = relu<add_prev1<block<N,1,tag1<SUBNET>>>>
//! ares_down<N>     = relu<add_prev2<avg_pool<2,2,2,2,skip1<tag2<block<N,2,tag1<SUBNET>>>>>>>
//! anet_type = loss_metric<fc_no_bias<128,avg_pool_everything<
//!             ares_down<256,                               // alevel0
//!             ares<256,ares<256,ares_down<256,             // alevel1
//!             ares<128,ares<128,ares_down<128,             // alevel2
//!             ares<64,ares<64,ares<64,ares_down<64,        // alevel3
//!             ares<32,ares<32,ares<32,                     // alevel4
//!             max_pool<3,3,2,2,relu<affine<con<32,7,7,2,2,
//!             input_rgb_image_sized<150>>>>>> ...>>>
//! ```
//!
//! # dlib's serialization
//!
//! Primitives (`dlib/serialize.h`, `dlib/float_details.h`):
//!
//! * Integers: one control byte, then that many value bytes, little endian. For signed
//!   types bit `0x80` of the control byte is the sign and the low nibble the byte count;
//!   for unsigned types the count is `control & 0x8F`. The count is never 0 (zero is
//!   `01 00`) and may not exceed the size of the C++ type being read.
//! * `bool`: the ASCII byte `'0'` or `'1'`.
//! * `std::string`: length (an `unsigned long`), then the bytes.
//! * `float`: dlib's portable format, an `int64` mantissa then an `int16` exponent, value
//!   `mantissa * 2^exponent`; exponents 32000, 32001, 32002 mean +inf, -inf, NaN.
//! * `tensor` (`dlib/cuda/tensor.h`): `int` version 2, four `long long` dimensions
//!   (num_samples, k, nr, nc), then the elements as raw 4-byte little-endian IEEE floats,
//!   row-major. An `alias_tensor` (a view into a layer's `params`) is `int` version 1
//!   and the four dimensions, no data.
//!
//! Layers (`dlib/dnn/core.h`): an `add_layer` writes its version, then **its whole
//! subnetwork**, then its own layer details and bookkeeping. So the file starts with the
//! outermost layer and runs down to the input, writing only a version number per layer
//! on the way down; the input layer comes next, and the layer details then follow from
//! the innermost layer outwards, i.e. in forward order:
//!
//! ```text
//! add_loss_layer : int 1, loss details, subnet
//! add_layer      : int 2, subnet, details, bool×3, x_grad, cached_output, params_grad
//!                  (version 1 has no params_grad)
//! add_layer over the input layer
//!                : int 3, input layer, details, bool×3, x_grad, cached_output,
//!                  grad_final, unsigned _sample_expansion_factor (version 2 lacks it)
//! add_tag_layer  : int 1, subnet        add_skip_layer: int 1, subnet
//! ```
//!
//! The tag and skip wrappers carry neither their kind nor their tag number, and nothing
//! names the `add_layer`s either, so the file cannot be read without knowing the network
//! type. This module therefore hard-codes `anet_type` ([`anet_type`]) and checks every
//! layer's details against it, the way dlib's typed `deserialize` does.
//!
//! Layer details, as found in the published file (older and newer versions are accepted
//! where dlib accepts them):
//!
//! * `"con_4"`: params tensor (all filters then the biases), `long` num_filters, `long`
//!   nr, nc, `int` stride_y, stride_x, padding_y, padding_x, alias `filters`
//!   (num_filters, k, nr, nc = OIHW), alias `biases`, four float learning-rate / weight
//!   decay multipliers; `con_5` adds `bool use_bias`, `con_6` also `bool use_relu`.
//! * `"affine_"`: params (gamma then beta), alias gamma, alias beta, `int` mode
//!   (0 = per channel); `affine_2` adds `bool disabled`. Output `x*gamma + beta`.
//! * `"relu_"`; `relu_2` adds `bool disabled`.
//! * `"max_pool_2"` / `"avg_pool_2"`: `long` nr, nc, `int` stride_y, stride_x,
//!   padding_y, padding_x; nr = nc = 0 means the whole image (`avg_pool_everything`).
//! * `"add_prev_"`: nothing more. The output is as large as the larger input in every
//!   dimension and the smaller one is zero-padded at the end (the downsampling shortcut
//!   of `ares_down` gets its extra channels, and in the last levels an extra row and
//!   column, this way).
//! * `"fc_2"`: `unsigned long` num_outputs, num_inputs, params (num_inputs × num_outputs,
//!   row-major: output = input · W, so W is already MatMul's right operand), alias
//!   weights, alias biases, `int` bias mode (1 = no bias), four floats; `fc_3` adds
//!   `bool use_bias`.
//! * `"input_rgb_image_sized"`: float avg_red, avg_green, avg_blue, `size_t` nr, nc. dlib
//!   feeds the network `(pixel - avg) / 256` per channel, planar RGB.
//! * `"loss_metric_2"`: float margin, float dist_thresh (0.04 and 0.6 here). It does not
//!   change the output: the descriptor is the fc layer's output.
//!
//! # The ONNX model
//!
//! Opset 13, IR version 7. Input `input` `[N,3,150,150]` float32, planar RGB, raw 0..255;
//! the graph starts with `Sub(avg_rgb)` and `Mul(1/256)`. Each layer maps to plain ops
//! (`Conv`, `Mul`+`Add` for affine, `Relu`, `MaxPool`, `AveragePool`, `Pad`+`Add` for
//! add_prev, `GlobalAveragePool`, `Flatten`+`MatMul`); the output is `descriptor`
//! `[N,128]`, not normalised. dlib's rule: same person if the Euclidean distance is
//! below 0.6.
//!
//! Node and initializer names (`<op>_<counter>`), operand order and metadata follow the
//! project's reference model, so converting the published `.dat` (sha256 `55533b28…`)
//! gives a file byte-identical to it (sha256 `58c1b6b3…`): a checksum can verify it.

use std::fmt;

// ------------------------------------------------------------------------------------
// Errors
// ------------------------------------------------------------------------------------

/// Why a `.dat` file could not be converted. Every variant names the byte offset in the
/// input where the problem was found and what was expected there.
#[derive(Debug, Clone, PartialEq, Eq)]
pub(crate) enum ConvertError {
    /// The file ended while `expected` was being read.
    UnexpectedEof { offset: usize, expected: &'static str },
    /// An integer whose control byte is invalid, or whose value does not fit the field.
    BadInteger { offset: usize, expected: &'static str },
    /// A `bool` byte other than `'0'` or `'1'`.
    BadBool { offset: usize, expected: &'static str },
    /// A version number dlib would not accept here.
    BadVersion { offset: usize, expected: &'static str, found: i64 },
    /// A layer name / version string other than the one `anet_type` has here.
    UnexpectedName { offset: usize, expected: &'static str, found: String },
    /// A number that contradicts `anet_type` or the layers before it.
    Mismatch { offset: usize, field: &'static str, expected: i64, found: i64 },
    /// Bytes after the end of the network.
    TrailingBytes { offset: usize, count: usize },
}

impl fmt::Display for ConvertError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::UnexpectedEof { offset, expected } => {
                write!(f, "byte {offset}: file ends, expected {expected}")
            }
            Self::BadInteger { offset, expected } => {
                write!(f, "byte {offset}: invalid integer, expected {expected}")
            }
            Self::BadBool { offset, expected } => {
                write!(f, "byte {offset}: invalid bool, expected {expected} ('0' or '1')")
            }
            Self::BadVersion { offset, expected, found } => {
                write!(f, "byte {offset}: expected {expected}, found version {found}")
            }
            Self::UnexpectedName { offset, expected, found } => {
                write!(f, "byte {offset}: expected {expected}, found {found:?}")
            }
            Self::Mismatch { offset, field, expected, found } => {
                write!(f, "byte {offset}: {field}: expected {expected}, found {found}")
            }
            Self::TrailingBytes { offset, count } => {
                write!(f, "byte {offset}: {count} bytes after the end of the network")
            }
        }
    }
}

impl std::error::Error for ConvertError {}

type Result<T> = std::result::Result<T, ConvertError>;

/// `a * b`, or an error naming `field` if that overflows.
fn mul(offset: usize, field: &'static str, a: i64, b: i64) -> Result<i64> {
    a.checked_mul(b).ok_or(ConvertError::BadInteger { offset, expected: field })
}

fn check(offset: usize, field: &'static str, expected: i64, found: i64) -> Result<()> {
    if expected == found { Ok(()) } else { Err(ConvertError::Mismatch { offset, field, expected, found }) }
}

// ------------------------------------------------------------------------------------
// Reading dlib's serialization
// ------------------------------------------------------------------------------------

/// A tensor's dimensions and where its float data lies in the input.
#[derive(Debug, Clone, Copy)]
struct TensorRef {
    offset: usize,
    dims: [i64; 4],
    /// Byte range of the little-endian f32 data in the input.
    data: (usize, usize),
}

impl TensorRef {
    fn len(&self) -> i64 {
        (self.data.1 - self.data.0) as i64 / 4
    }
}

struct Reader<'a> {
    data: &'a [u8],
    pos: usize,
}

impl<'a> Reader<'a> {
    fn new(data: &'a [u8]) -> Self {
        Reader { data, pos: 0 }
    }

    fn take(&mut self, n: usize, expected: &'static str) -> Result<&'a [u8]> {
        let offset = self.pos;
        match self.data.get(offset..).and_then(|rest| rest.get(..n)) {
            Some(bytes) => {
                self.pos += n;
                Ok(bytes)
            }
            None => Err(ConvertError::UnexpectedEof { offset, expected }),
        }
    }

    fn byte(&mut self, expected: &'static str) -> Result<u8> {
        Ok(self.take(1, expected)?[0])
    }

    /// A signed integer of a C++ type `max_bytes` wide (`int` = 4, `long` = 8 on LP64).
    fn int(&mut self, max_bytes: usize, expected: &'static str) -> Result<i64> {
        let offset = self.pos;
        let control = self.byte(expected)?;
        let negative = control & 0x80 != 0;
        let size = usize::from(control & 0x0F);
        if size == 0 || size > max_bytes {
            return Err(ConvertError::BadInteger { offset, expected });
        }
        let magnitude = le_uint(self.take(size, expected)?);
        let limit = 1u64 << (8 * max_bytes - 1); // |i_min| of the C++ type
        let value = match (negative, magnitude) {
            (false, m) if m < limit => m as i64,
            (true, m) if m <= limit => (m as i128).wrapping_neg() as i64,
            _ => return Err(ConvertError::BadInteger { offset, expected }),
        };
        Ok(value)
    }

    /// An unsigned integer of a C++ type `max_bytes` wide.
    fn uint(&mut self, max_bytes: usize, expected: &'static str) -> Result<u64> {
        let offset = self.pos;
        let size = usize::from(self.byte(expected)? & 0x8F);
        if size == 0 || size > max_bytes {
            return Err(ConvertError::BadInteger { offset, expected });
        }
        Ok(le_uint(self.take(size, expected)?))
    }

    fn int32(&mut self, expected: &'static str) -> Result<i64> {
        self.int(4, expected)
    }

    fn int64(&mut self, expected: &'static str) -> Result<i64> {
        self.int(8, expected)
    }

    /// A version `int` that must lie in `lo..=hi`.
    fn version(&mut self, lo: i64, hi: i64, expected: &'static str) -> Result<i64> {
        let offset = self.pos;
        let found = self.int32(expected)?;
        if (lo..=hi).contains(&found) { Ok(found) } else { Err(ConvertError::BadVersion { offset, expected, found }) }
    }

    fn boolean(&mut self, expected: &'static str) -> Result<bool> {
        let offset = self.pos;
        match self.byte(expected)? {
            b'0' => Ok(false),
            b'1' => Ok(true),
            _ => Err(ConvertError::BadBool { offset, expected }),
        }
    }

    /// A `float` in dlib's portable (mantissa, exponent) format.
    fn float(&mut self, expected: &'static str) -> Result<f32> {
        let mantissa = self.int(8, expected)?;
        let exponent = self.int(2, expected)?;
        Ok(match exponent {
            32000 => f32::INFINITY,
            32001 => f32::NEG_INFINITY,
            e if e >= 32002 => f32::NAN,
            // dlib: std::ldexp((float)mantissa, exponent); scaling an f64 by a power of
            // two is exact, so only the final rounding to f32 remains.
            e => ldexp(f64::from(mantissa as f32), e as i32) as f32,
        })
    }

    /// A `std::string`; returns the raw bytes.
    fn string(&mut self, expected: &'static str) -> Result<&'a [u8]> {
        let offset = self.pos;
        let len = self.uint(8, expected)?;
        let eof = ConvertError::UnexpectedEof { offset, expected };
        let len = usize::try_from(len).map_err(|_| eof.clone())?;
        // Report a short string at its start, where its length is.
        self.take(len, expected).map_err(|_| eof)
    }

    /// A layer's version string, which must be one of `accepted`.
    fn name(&mut self, accepted: &[&'static str], expected: &'static str) -> Result<&'static str> {
        let offset = self.pos;
        let found = self.string(expected)?;
        accepted.iter().copied().find(|a| a.as_bytes() == found).ok_or_else(|| ConvertError::UnexpectedName {
            offset,
            expected,
            found: String::from_utf8_lossy(&found[..found.len().min(64)]).into_owned(),
        })
    }

    fn dims(&mut self, expected: &'static str) -> Result<[i64; 4]> {
        let mut dims = [0i64; 4];
        for d in &mut dims {
            let offset = self.pos;
            *d = self.int64(expected)?;
            if *d < 0 {
                return Err(ConvertError::BadInteger { offset, expected });
            }
        }
        Ok(dims)
    }

    /// A `resizable_tensor`: its data stays in the input, only its position is kept.
    fn tensor(&mut self, expected: &'static str) -> Result<TensorRef> {
        let offset = self.pos;
        self.version(2, 2, expected)?;
        let dims = self.dims(expected)?;
        let bytes = dims
            .iter()
            .try_fold(4usize, |acc, &d| acc.checked_mul(usize::try_from(d).ok()?))
            .ok_or(ConvertError::BadInteger { offset, expected })?;
        let start = self.pos;
        self.take(bytes, expected)?;
        Ok(TensorRef { offset, dims, data: (start, self.pos) })
    }

    /// An `alias_tensor` (shape only).
    fn alias(&mut self, expected: &'static str) -> Result<[i64; 4]> {
        self.version(1, 1, expected)?;
        self.dims(expected)
    }
}

fn le_uint(bytes: &[u8]) -> u64 {
    bytes.iter().rev().fold(0u64, |acc, &b| (acc << 8) | u64::from(b))
}

/// `x * 2^e`, exact as long as the result is a normal f64 (as C's `ldexp`).
fn ldexp(mut x: f64, mut e: i32) -> f64 {
    let pow2 = |k: i32| f64::from_bits(((k + 1023) as u64) << 52); // 2^k, |k| <= 1000
    while e > 1000 {
        x *= pow2(1000);
        e -= 1000;
    }
    while e < -1000 {
        x *= pow2(-1000);
        e += 1000;
    }
    x * pow2(e)
}

// ------------------------------------------------------------------------------------
// The network type
// ------------------------------------------------------------------------------------

/// One layer of the network type, as written in dlib's template (the expected values).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Arch {
    /// `con<filters, size, size, stride, stride>` with dlib's default padding.
    Con {
        filters: i64,
        size: i64,
        stride: i64,
    },
    Affine,
    Relu,
    /// `max_pool<size, size, stride, stride>`, default padding.
    MaxPool {
        size: i64,
        stride: i64,
    },
    /// `avg_pool<size, size, stride, stride>`; size 0 is `avg_pool_everything`.
    AvgPool {
        size: i64,
        stride: i64,
    },
    /// `add_prevN`: add the output of the nearest `tagN` below. `tagged_first` only
    /// orders the two operands of the ONNX `Add` (residual branch first, shortcut
    /// second, as in the reference model); the sum is the same either way.
    AddPrev {
        tag: u8,
        tagged_first: bool,
    },
    /// `tagN`: marks its input for a later `add_prevN` / `skipN`.
    Tag(u8),
    /// `skipN`: outputs what `tagN` marked.
    Skip(u8),
    /// `fc_no_bias<outputs>`.
    FcNoBias {
        outputs: i64,
    },
}

/// The input layer of `anet_type`: `input_rgb_image_sized<150>`.
pub(crate) const INPUT_SIZE: i64 = 150;

/// `anet_type` in forward order, from the layer just above the input to the one just
/// below the loss.
pub(crate) fn anet_type() -> Vec<Arch> {
    use Arch::*;
    fn block(v: &mut Vec<Arch>, n: i64, stride: i64) {
        v.extend([Con { filters: n, size: 3, stride }, Affine, Relu, Con { filters: n, size: 3, stride: 1 }, Affine]);
    }
    fn ares(v: &mut Vec<Arch>, n: i64) {
        v.push(Tag(1));
        block(v, n, 1);
        v.extend([AddPrev { tag: 1, tagged_first: false }, Relu]);
    }
    fn ares_down(v: &mut Vec<Arch>, n: i64) {
        v.push(Tag(1));
        block(v, n, 2);
        v.extend([Tag(2), Skip(1), AvgPool { size: 2, stride: 2 }, AddPrev { tag: 2, tagged_first: true }, Relu]);
    }
    let mut v = vec![Con { filters: 32, size: 7, stride: 2 }, Affine, Relu, MaxPool { size: 3, stride: 2 }];
    for _ in 0..3 {
        ares(&mut v, 32); // alevel4
    }
    ares_down(&mut v, 64); // alevel3
    for _ in 0..3 {
        ares(&mut v, 64);
    }
    ares_down(&mut v, 128); // alevel2
    for _ in 0..2 {
        ares(&mut v, 128);
    }
    ares_down(&mut v, 256); // alevel1
    for _ in 0..2 {
        ares(&mut v, 256);
    }
    ares_down(&mut v, 256); // alevel0
    v.extend([AvgPool { size: 0, stride: 1 }, FcNoBias { outputs: 128 }]);
    v
}

// ------------------------------------------------------------------------------------
// Parsing the file
// ------------------------------------------------------------------------------------

/// A layer as read from the file. Weights are byte ranges of little-endian f32 data in
/// the input, in dlib's layout.
#[derive(Debug, Clone)]
enum Layer {
    Con {
        offset: usize,
        /// OIHW.
        dims: [i64; 4],
        stride: i64,
        padding: i64,
        weights: (usize, usize),
        bias: Option<(usize, usize)>,
        relu: bool,
    },
    Affine {
        offset: usize,
        channels: i64,
        gamma: (usize, usize),
        beta: (usize, usize),
        disabled: bool,
    },
    Relu {
        disabled: bool,
    },
    Pool {
        offset: usize,
        max: bool,
        size: i64,
        stride: i64,
        padding: i64,
    },
    AddPrev {
        offset: usize,
        tag: u8,
        tagged_first: bool,
    },
    Tag(u8),
    Skip {
        offset: usize,
        tag: u8,
    },
    Fc {
        offset: usize,
        inputs: i64,
        outputs: i64,
        weights: (usize, usize),
    },
}

#[derive(Debug, Clone)]
struct Net {
    avg_rgb: [f32; 3],
    dist_thresh: f32,
    layers: Vec<Layer>,
}

fn parse(dat: &[u8]) -> Result<Net> {
    let arch = anet_type();
    let mut r = Reader::new(dat);

    // add_loss_layer<loss_metric_, ...>
    r.version(1, 1, "add_loss_layer version 1")?;
    let dist_thresh = match r.name(&["loss_metric_", "loss_metric_2"], "loss_metric_ or loss_metric_2")? {
        "loss_metric_" => 0.75,
        _ => {
            r.float("loss_metric_ margin")?;
            r.float("loss_metric_ dist_thresh")?
        }
    };

    // Going down: one version number per wrapper, outermost first.
    let mut versions = vec![0i64; arch.len()];
    for (i, a) in arch.iter().enumerate().rev() {
        versions[i] = match a {
            Arch::Tag(_) => r.version(1, 1, "add_tag_layer version 1")?,
            Arch::Skip(_) => r.version(1, 1, "add_skip_layer version 1")?,
            _ if i == 0 => r.version(2, 3, "add_layer (over the input layer) version 2 or 3")?,
            _ => r.version(1, 2, "add_layer version 1 or 2")?,
        };
    }

    // The input layer.
    r.name(&["input_rgb_image_sized"], "input_rgb_image_sized")?;
    let avg_rgb = [r.float("input avg_red")?, r.float("input avg_green")?, r.float("input avg_blue")?];
    for field in ["input_rgb_image_sized rows", "input_rgb_image_sized columns"] {
        let offset = r.pos;
        let n = r.uint(8, field)?;
        check(offset, field, INPUT_SIZE, i64::try_from(n).unwrap_or(-1))?;
    }

    // Coming back up: each add_layer's details and bookkeeping, innermost first.
    let mut layers = Vec::with_capacity(arch.len());
    for (i, a) in arch.iter().enumerate() {
        let layer = match a {
            Arch::Tag(_) | Arch::Skip(_) => read_details(&mut r, a)?,
            _ => {
                let layer = read_details(&mut r, a)?;
                read_add_layer_tail(&mut r, i == 0, versions[i])?;
                layer
            }
        };
        layers.push(layer);
    }

    if r.pos != dat.len() {
        return Err(ConvertError::TrailingBytes { offset: r.pos, count: dat.len() - r.pos });
    }
    Ok(Net { avg_rgb, dist_thresh, layers })
}

/// What `add_layer` writes after its layer's details.
fn read_add_layer_tail(r: &mut Reader, over_input: bool, version: i64) -> Result<()> {
    r.boolean("add_layer this_layer_setup_called")?;
    r.boolean("add_layer gradient_input_is_stale")?;
    r.boolean("add_layer get_output_and_gradient_input_disabled")?;
    r.tensor("add_layer x_grad tensor")?;
    r.tensor("add_layer cached_output tensor")?;
    if over_input {
        r.tensor("add_layer grad_final tensor")?;
        if version >= 3 {
            r.uint(4, "add_layer _sample_expansion_factor")?;
        }
    } else if version >= 2 {
        r.tensor("add_layer params_grad tensor")?;
    }
    Ok(())
}

/// dlib's default padding for a window of `size` with `stride`.
fn default_padding(size: i64, stride: i64) -> i64 {
    if stride != 1 { 0 } else { size / 2 }
}

/// Four learning-rate / weight-decay multipliers (unused for inference).
fn skip_floats(r: &mut Reader, n: usize, expected: &'static str) -> Result<()> {
    for _ in 0..n {
        r.float(expected)?;
    }
    Ok(())
}

/// Reads `field` as a signed integer of `bytes` width and checks it against `expected`.
fn expect_int(r: &mut Reader, bytes: usize, field: &'static str, expected: i64) -> Result<i64> {
    let offset = r.pos;
    let found = r.int(bytes, field)?;
    check(offset, field, expected, found)?;
    Ok(found)
}

fn read_details(r: &mut Reader, arch: &Arch) -> Result<Layer> {
    let offset = r.pos;
    match *arch {
        Arch::Con { filters, size, stride } => {
            let version = r.name(&["con_4", "con_5", "con_6"], "con_4, con_5 or con_6")?;
            let params = r.tensor("con_ params tensor")?;
            expect_int(r, 8, "con_ num_filters", filters)?;
            expect_int(r, 8, "con_ nr", size)?;
            expect_int(r, 8, "con_ nc", size)?;
            expect_int(r, 4, "con_ stride_y", stride)?;
            expect_int(r, 4, "con_ stride_x", stride)?;
            let padding = default_padding(size, stride);
            expect_int(r, 4, "con_ padding_y", padding)?;
            expect_int(r, 4, "con_ padding_x", padding)?;
            let fo = r.pos;
            let dims = r.alias("con_ filters alias_tensor")?;
            check(fo, "con_ filters alias num_samples", filters, dims[0])?;
            check(fo, "con_ filters alias nr", size, dims[2])?;
            check(fo, "con_ filters alias nc", size, dims[3])?;
            r.alias("con_ biases alias_tensor")?;
            skip_floats(r, 4, "con_ learning rate / weight decay multiplier")?;
            let use_bias = version == "con_4" || r.boolean("con_ use_bias")?;
            let relu = version == "con_6" && r.boolean("con_ use_relu")?;
            let field = "con_ filters alias size";
            let n_weights = dims.iter().try_fold(1, |acc, &d| mul(fo, field, acc, d))?;
            let n_params = n_weights
                .checked_add(if use_bias { filters } else { 0 })
                .ok_or(ConvertError::BadInteger { offset: fo, expected: field })?;
            check(params.offset, "con_ params size (filters + biases)", n_params, params.len())?;
            let split = params.data.0 + 4 * n_weights as usize;
            Ok(Layer::Con {
                offset,
                dims,
                stride,
                padding,
                weights: (params.data.0, split),
                bias: use_bias.then_some((split, params.data.1)),
                relu,
            })
        }
        Arch::Affine => {
            let version = r.name(&["affine_", "affine_2"], "affine_ or affine_2")?;
            let params = r.tensor("affine_ params tensor")?;
            let go = r.pos;
            let gamma = r.alias("affine_ gamma alias_tensor")?;
            check(go, "affine_ gamma alias num_samples", 1, gamma[0])?;
            check(go, "affine_ gamma alias nr", 1, gamma[2])?;
            check(go, "affine_ gamma alias nc", 1, gamma[3])?;
            let bo = r.pos;
            let beta = r.alias("affine_ beta alias_tensor")?;
            for (g, b) in gamma.iter().zip(beta.iter()) {
                check(bo, "affine_ beta alias (same shape as gamma)", *g, *b)?;
            }
            expect_int(r, 4, "affine_ mode (0 = CONV_MODE)", 0)?;
            let disabled = version == "affine_2" && r.boolean("affine_ disabled")?;
            let channels = gamma[1];
            let size = mul(go, "affine_ gamma alias size", 2, channels)?;
            check(params.offset, "affine_ params size (gamma + beta)", size, params.len())?;
            let split = params.data.0 + 4 * channels as usize;
            Ok(Layer::Affine {
                offset,
                channels,
                gamma: (params.data.0, split),
                beta: (split, params.data.1),
                disabled,
            })
        }
        Arch::Relu => {
            let version = r.name(&["relu_", "relu_2"], "relu_ or relu_2")?;
            let disabled = version == "relu_2" && r.boolean("relu_ disabled")?;
            Ok(Layer::Relu { disabled })
        }
        Arch::MaxPool { size, stride } | Arch::AvgPool { size, stride } => {
            let max = matches!(arch, Arch::MaxPool { .. });
            if max {
                r.name(&["max_pool_2"], "max_pool_2")?;
            } else {
                r.name(&["avg_pool_2"], "avg_pool_2")?;
            }
            expect_int(r, 8, "pool nr", size)?;
            expect_int(r, 8, "pool nc", size)?;
            expect_int(r, 4, "pool stride_y", stride)?;
            expect_int(r, 4, "pool stride_x", stride)?;
            let padding = if size == 0 { 0 } else { default_padding(size, stride) };
            expect_int(r, 4, "pool padding_y", padding)?;
            expect_int(r, 4, "pool padding_x", padding)?;
            Ok(Layer::Pool { offset, max, size, stride, padding })
        }
        Arch::AddPrev { tag, tagged_first } => {
            r.name(&["add_prev_"], "add_prev_")?;
            Ok(Layer::AddPrev { offset, tag, tagged_first })
        }
        Arch::FcNoBias { outputs } => {
            let version = r.name(&["fc_2", "fc_3"], "fc_2 or fc_3")?;
            let no = r.pos;
            let n_out = r.uint(8, "fc_ num_outputs")?;
            check(no, "fc_ num_outputs", outputs, i64::try_from(n_out).unwrap_or(-1))?;
            let ni = r.pos;
            let n_in = r.uint(8, "fc_ num_inputs")?;
            let inputs =
                i64::try_from(n_in).map_err(|_| ConvertError::BadInteger { offset: ni, expected: "fc_ num_inputs" })?;
            let params = r.tensor("fc_ params tensor")?;
            // FC_NO_BIAS: params has num_inputs rows of num_outputs weights.
            check(params.offset, "fc_ params num_samples (num_inputs)", inputs, params.dims[0])?;
            check(params.offset, "fc_ params k (num_outputs)", outputs, params.dims[1])?;
            let size = mul(ni, "fc_ num_inputs", inputs, outputs)?;
            check(params.offset, "fc_ params size", size, params.len())?;
            r.alias("fc_ weights alias_tensor")?;
            r.alias("fc_ biases alias_tensor")?;
            expect_int(r, 4, "fc_ bias mode (1 = FC_NO_BIAS)", 1)?;
            skip_floats(r, 4, "fc_ learning rate / weight decay multiplier")?;
            if version == "fc_3" {
                r.boolean("fc_ use_bias")?;
            }
            Ok(Layer::Fc { offset, inputs, outputs, weights: params.data })
        }
        // Tags and skips write nothing of their own after the subnetwork.
        Arch::Tag(tag) => Ok(Layer::Tag(tag)),
        Arch::Skip(tag) => Ok(Layer::Skip { offset, tag }),
    }
}

// ------------------------------------------------------------------------------------
// Protobuf writer (just what ONNX needs)
// ------------------------------------------------------------------------------------

/// One protobuf message being encoded.
#[derive(Default)]
struct Pb(Vec<u8>);

impl Pb {
    fn varint(&mut self, mut v: u64) {
        while v >= 0x80 {
            self.0.push((v as u8) | 0x80);
            v >>= 7;
        }
        self.0.push(v as u8);
    }
    fn key(&mut self, field: u32, wire_type: u8) {
        self.varint(u64::from(field) << 3 | u64::from(wire_type));
    }
    /// int32 / int64 / enum field (negative values as 10-byte two's complement).
    fn int(&mut self, field: u32, v: i64) -> &mut Self {
        self.key(field, 0);
        self.varint(v as u64);
        self
    }
    fn bytes(&mut self, field: u32, b: &[u8]) -> &mut Self {
        self.key(field, 2);
        self.varint(b.len() as u64);
        self.0.extend_from_slice(b);
        self
    }
    fn str(&mut self, field: u32, s: &str) -> &mut Self {
        self.bytes(field, s.as_bytes())
    }
    fn msg(&mut self, field: u32, m: &Pb) -> &mut Self {
        self.bytes(field, &m.0)
    }
}

// onnx.proto field numbers and enum values used below.
const TENSOR_FLOAT: i64 = 1;
const TENSOR_INT64: i64 = 7;
const ATTR_INTS: i64 = 7;
const ATTR_INT: i64 = 2;
const ATTR_STRING: i64 = 3;

enum Attr {
    Int(i64),
    Ints(Vec<i64>),
    Str(&'static str),
}

fn attribute(name: &str, value: &Attr) -> Pb {
    let mut a = Pb::default();
    a.str(1, name); // AttributeProto.name
    match value {
        Attr::Int(i) => {
            a.int(3, *i).int(20, ATTR_INT);
        }
        Attr::Ints(v) => {
            for i in v {
                a.int(8, *i);
            }
            a.int(20, ATTR_INTS);
        }
        Attr::Str(s) => {
            a.str(4, s).int(20, ATTR_STRING);
        }
    }
    a
}

/// TensorProto with `raw_data` (little endian, as ONNX requires).
fn tensor_proto(name: &str, dims: &[i64], data_type: i64, raw: &[u8]) -> Pb {
    let mut t = Pb::default();
    for d in dims {
        t.int(1, *d); // dims
    }
    t.int(2, data_type).str(8, name).bytes(9, raw);
    t
}

/// ValueInfoProto of a float tensor; `None` dimensions are the batch parameter `N`.
fn value_info(name: &str, dims: &[Option<i64>]) -> Pb {
    let mut shape = Pb::default();
    for d in dims {
        let mut dim = Pb::default();
        match d {
            Some(v) => dim.int(1, *v), // dim_value
            None => dim.str(2, "N"),   // dim_param
        };
        shape.msg(1, &dim);
    }
    let mut tensor_type = Pb::default();
    tensor_type.int(1, TENSOR_FLOAT).msg(2, &shape);
    let mut ty = Pb::default();
    ty.msg(1, &tensor_type); // TypeProto.tensor_type
    let mut vi = Pb::default();
    vi.str(1, name).msg(2, &ty);
    vi
}

// ------------------------------------------------------------------------------------
// Building the ONNX graph
// ------------------------------------------------------------------------------------

/// A value in the graph and its shape (C, H, W) per sample.
#[derive(Debug, Clone)]
struct Value {
    name: String,
    shape: [i64; 3],
}

struct Graph<'a> {
    dat: &'a [u8],
    nodes: Pb,
    initializers: Pb,
    counter: usize,
}

impl<'a> Graph<'a> {
    fn fresh(&mut self, prefix: &str) -> String {
        self.counter += 1;
        format!("{prefix}_{}", self.counter)
    }

    fn init_f32(&mut self, prefix: &str, dims: &[i64], range: (usize, usize)) -> String {
        let name = self.fresh(prefix);
        let raw = &self.dat[range.0..range.1];
        self.initializers.msg(5, &tensor_proto(&name, dims, TENSOR_FLOAT, raw));
        name
    }

    fn init_raw(&mut self, prefix: &str, dims: &[i64], data_type: i64, raw: &[u8]) -> String {
        let name = self.fresh(prefix);
        self.initializers.msg(5, &tensor_proto(&name, dims, data_type, raw));
        name
    }

    /// Adds a node; returns its output name (`output` or a fresh one).
    fn node(&mut self, op: &str, inputs: &[&str], attrs: &[(&str, Attr)], output: Option<&str>) -> String {
        let name = match output {
            Some(o) => o.to_string(),
            None => self.fresh(&op.to_ascii_lowercase()),
        };
        let mut n = Pb::default();
        for i in inputs {
            n.str(1, i);
        }
        n.str(2, &name).str(3, &name).str(4, op);
        for (k, v) in attrs {
            n.msg(5, &attribute(k, v));
        }
        self.nodes.msg(1, &n);
        name
    }

    /// Zero-pads `v` at the end of each dimension up to `shape` (dlib's add_prev).
    fn pad_to(&mut self, v: &Value, shape: [i64; 3]) -> String {
        if v.shape == shape {
            return v.name.clone();
        }
        let mut pads = [0i64; 8]; // begins N,C,H,W then ends N,C,H,W
        for d in 0..3 {
            pads[5 + d] = shape[d] - v.shape[d];
        }
        let raw: Vec<u8> = pads.iter().flat_map(|p| p.to_le_bytes()).collect();
        let pads_name = self.init_raw("pads", &[8], TENSOR_INT64, &raw);
        self.node("Pad", &[&v.name, &pads_name], &[("mode", Attr::Str("constant"))], None)
    }
}

fn f32_bytes(values: &[f32]) -> Vec<u8> {
    values.iter().flat_map(|v| v.to_le_bytes()).collect()
}

/// Output size of a dlib convolution / pooling window (same as ONNX, floor mode).
fn window_out(offset: usize, field: &'static str, input: i64, size: i64, stride: i64, pad: i64) -> Result<i64> {
    let span = input + 2 * pad - size;
    if span < 0 {
        return Err(ConvertError::Mismatch { offset, field, expected: size, found: input + 2 * pad });
    }
    Ok(span / stride + 1)
}

/// `ModelProto.producer_name` (the same as in the project's reference model, so that
/// the converted file is byte-identical to it).
pub(crate) const PRODUCER: &str = "dlib2onnx (own converter)";

/// Name of the graph input.
pub(crate) const INPUT_NAME: &str = "input";
/// Name of the graph output.
pub(crate) const OUTPUT_NAME: &str = "descriptor";

fn build_onnx(dat: &[u8], net: &Net) -> Result<Vec<u8>> {
    let mut g = Graph { dat, nodes: Pb::default(), initializers: Pb::default(), counter: 0 };

    // Input normalisation, as dlib's input_rgb_image_sized: (x - avg) / 256.
    let sub = g.fresh("sub");
    let mul = g.fresh("mul");
    let avg = "avg_rgb";
    g.initializers.msg(5, &tensor_proto(avg, &[1, 3, 1, 1], TENSOR_FLOAT, &f32_bytes(&net.avg_rgb)));
    g.initializers.msg(5, &tensor_proto("inv256", &[], TENSOR_FLOAT, &f32_bytes(&[1.0 / 256.0])));
    g.node("Sub", &[INPUT_NAME, avg], &[], Some(&sub));
    g.node("Mul", &[&sub, "inv256"], &[], Some(&mul));

    let mut cur = Value { name: mul, shape: [3, INPUT_SIZE, INPUT_SIZE] };
    let mut tags: [Option<Value>; 11] = Default::default();
    let mut descriptor_len = 0;

    for layer in &net.layers {
        match layer {
            Layer::Con { offset, dims, stride, padding, weights, bias, relu } => {
                check(*offset, "con_ input channels (filters alias k)", cur.shape[0], dims[1])?;
                let h =
                    window_out(*offset, "con_ filter rows vs. input rows", cur.shape[1], dims[2], *stride, *padding)?;
                let w = window_out(
                    *offset,
                    "con_ filter columns vs. input columns",
                    cur.shape[2],
                    dims[3],
                    *stride,
                    *padding,
                )?;
                let wn = g.init_f32("W", dims, *weights);
                let mut inputs = vec![cur.name.clone(), wn];
                if let Some(b) = bias {
                    inputs.push(g.init_f32("B", &dims[..1], *b));
                }
                let inputs: Vec<&str> = inputs.iter().map(String::as_str).collect();
                let attrs = [
                    ("kernel_shape", Attr::Ints(vec![dims[2], dims[3]])),
                    ("pads", Attr::Ints(vec![*padding; 4])),
                    ("strides", Attr::Ints(vec![*stride, *stride])),
                ];
                let mut name = g.node("Conv", &inputs, &attrs, None);
                if *relu {
                    name = g.node("Relu", &[&name], &[], None);
                }
                cur = Value { name, shape: [dims[0], h, w] };
            }
            Layer::Affine { offset, channels, gamma, beta, disabled } => {
                check(*offset, "affine_ channels", cur.shape[0], *channels)?;
                if !disabled {
                    let shape = [1, *channels, 1, 1];
                    let gn = g.init_f32("g", &shape, *gamma);
                    let bn = g.init_f32("b", &shape, *beta);
                    let m = g.node("Mul", &[&cur.name, &gn], &[], None);
                    cur.name = g.node("Add", &[&m, &bn], &[], None);
                }
            }
            Layer::Relu { disabled } => {
                if !disabled {
                    cur.name = g.node("Relu", &[&cur.name], &[], None);
                }
            }
            Layer::Pool { max, size: 0, .. } => {
                let op = if *max { "GlobalMaxPool" } else { "GlobalAveragePool" };
                cur = Value { name: g.node(op, &[&cur.name], &[], None), shape: [cur.shape[0], 1, 1] };
            }
            Layer::Pool { offset, max, size, stride, padding } => {
                let h = window_out(*offset, "pool window vs. input rows", cur.shape[1], *size, *stride, *padding)?;
                let w = window_out(*offset, "pool window vs. input columns", cur.shape[2], *size, *stride, *padding)?;
                let mut attrs = vec![
                    ("kernel_shape", Attr::Ints(vec![*size, *size])),
                    ("strides", Attr::Ints(vec![*stride, *stride])),
                ];
                if *max || *padding != 0 {
                    // dlib averages only the part of a window inside the image
                    // (`mean(subm_clipped(..))`), which is ONNX's count_include_pad = 0.
                    attrs.insert(1, ("pads", Attr::Ints(vec![*padding; 4])));
                }
                let op = if *max { "MaxPool" } else { "AveragePool" };
                cur = Value { name: g.node(op, &[&cur.name], &attrs, None), shape: [cur.shape[0], h, w] };
            }
            Layer::Tag(t) => tags[usize::from(*t)] = Some(cur.clone()),
            Layer::Skip { offset, tag } => {
                cur = tags[usize::from(*tag)].clone().ok_or(ConvertError::Mismatch {
                    offset: *offset,
                    field: "skip tag",
                    expected: i64::from(*tag),
                    found: 0,
                })?;
            }
            Layer::AddPrev { offset, tag, tagged_first } => {
                let other = tags[usize::from(*tag)].clone().ok_or(ConvertError::Mismatch {
                    offset: *offset,
                    field: "add_prev tag",
                    expected: i64::from(*tag),
                    found: 0,
                })?;
                let shape = [0, 1, 2].map(|d| cur.shape[d].max(other.shape[d]));
                // dlib: tt::add(output, sub.get_output(), layer<tag>(sub).get_output()),
                // each operand zero-padded at the end to the larger shape.
                let (first, second) = if *tagged_first { (&other, &cur) } else { (&cur, &other) };
                let a = g.pad_to(first, shape);
                let b = g.pad_to(second, shape);
                cur = Value { name: g.node("Add", &[&a, &b], &[], None), shape };
            }
            Layer::Fc { offset, inputs, outputs, weights } => {
                check(*offset, "fc_ num_inputs", cur.shape.iter().product(), *inputs)?;
                let flat = g.node("Flatten", &[&cur.name], &[("axis", Attr::Int(1))], None);
                let wn = "fc_W";
                g.initializers
                    .msg(5, &tensor_proto(wn, &[*inputs, *outputs], TENSOR_FLOAT, &dat[weights.0..weights.1]));
                let mut n = Pb::default();
                n.str(1, &flat).str(1, wn).str(2, OUTPUT_NAME).str(3, "fc").str(4, "MatMul");
                g.nodes.msg(1, &n);
                cur = Value { name: OUTPUT_NAME.to_string(), shape: [*outputs, 1, 1] };
                descriptor_len = *outputs;
            }
        }
    }
    check(dat.len(), "network ends with fc_no_bias (descriptor length)", 128, descriptor_len)?;

    let mut graph = g.nodes;
    graph.str(2, "dlib_face_recognition_resnet_model_v1");
    graph.0.extend_from_slice(&g.initializers.0);
    graph.msg(11, &value_info(INPUT_NAME, &[None, Some(3), Some(INPUT_SIZE), Some(INPUT_SIZE)]));
    graph.msg(12, &value_info(OUTPUT_NAME, &[None, Some(descriptor_len)]));

    let doc = format!(
        "dlib_face_recognition_resnet_model_v1 (Davis E. King, CC0-1.0) converted to ONNX. \
         Input: RGB planar float32 0..255, {INPUT_SIZE}x{INPUT_SIZE} aligned face chip. \
         Output: {descriptor_len}-d descriptor; dlib same-person rule: euclidean distance < {:.2}.",
        net.dist_thresh
    );
    let mut opset = Pb::default();
    opset.str(1, "").int(2, 13);
    let mut model = Pb::default();
    model
        .int(1, 7) // ir_version
        .str(2, PRODUCER)
        .str(6, &doc)
        .msg(7, &graph) // fields in number order, as protobuf's own serializers write them
        .msg(8, &opset);
    Ok(model.0)
}

/// Converts dlib's `dlib_face_recognition_resnet_model_v1.dat` into an ONNX model
/// (input `input` `[N,3,150,150]` raw RGB 0..255, output `descriptor` `[N,128]`).
pub(crate) fn convert(dat: &[u8]) -> std::result::Result<Vec<u8>, ConvertError> {
    let net = parse(dat)?;
    build_onnx(dat, &net)
}

// ------------------------------------------------------------------------------------
// Tests
// ------------------------------------------------------------------------------------

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn integers() {
        let mut r = Reader::new(&[0x01, 0x00, 0x01, 0x02, 0x81, 0x1c, 0x02, 0x34, 0x12, 0x05]);
        assert_eq!(r.int32("a").unwrap(), 0);
        assert_eq!(r.int32("b").unwrap(), 2);
        assert_eq!(r.int32("c").unwrap(), -28);
        assert_eq!(r.int32("d").unwrap(), 0x1234);
        assert_eq!(r.int(2, "e"), Err(ConvertError::BadInteger { offset: 9, expected: "e" }));
        let mut r = Reader::new(&[0x00]);
        assert!(matches!(r.int32("zero-length"), Err(ConvertError::BadInteger { offset: 0, .. })));
        let mut r = Reader::new(&[0x04, 0xff, 0xff, 0xff, 0xff]);
        assert!(matches!(r.int32("too big for int"), Err(ConvertError::BadInteger { .. })));
    }

    #[test]
    fn floats() {
        // 0.04 and 0.6 as written by dlib for loss_metric_2.
        let mut r = Reader::new(&[0x03, 0x0a, 0xd7, 0xa3, 0x81, 0x1c, 0x03, 0x9a, 0x99, 0x99, 0x81, 0x18]);
        assert_eq!(r.float("margin").unwrap(), 0.04f32);
        assert_eq!(r.float("thresh").unwrap(), 0.6f32);
        let mut r = Reader::new(&[0x01, 0x00, 0x02, 0x00, 0x7d]);
        assert_eq!(r.float("inf").unwrap(), f32::INFINITY);
    }

    #[test]
    fn malformed_headers() {
        assert_eq!(convert(&[]), Err(ConvertError::UnexpectedEof { offset: 0, expected: "add_loss_layer version 1" }));
        assert!(matches!(convert(&[0x01, 0x02]), Err(ConvertError::BadVersion { offset: 0, found: 2, .. })));
        let mut bad_name = vec![0x01, 0x01, 0x01, 0x04];
        bad_name.extend_from_slice(b"fc_2");
        assert!(matches!(convert(&bad_name), Err(ConvertError::UnexpectedName { offset: 2, .. })));
        // A string length far beyond the end of the file.
        let huge = [0x01, 0x01, 0x08, 0xff, 0xff, 0xff, 0xff, 0xff, 0xff, 0xff, 0xff];
        assert!(matches!(convert(&huge), Err(ConvertError::UnexpectedEof { offset: 2, .. })));
    }

    #[test]
    fn architecture_counts() {
        let a = anet_type();
        let convs = a.iter().filter(|l| matches!(l, Arch::Con { .. })).count();
        assert_eq!(convs, 29);
        assert_eq!(a.len(), 130);
    }

    /// The published network converts, and every truncation and many single-byte corruptions
    /// fail cleanly (no panic).
    #[test]
    #[ignore = "real engine: cargo xtask test"]
    fn the_published_network_converts_and_damaged_copies_fail_cleanly() {
        let path = std::env::var_os("BOTRONKA_DLIB_DAT").expect("BOTRONKA_DLIB_DAT: run cargo xtask test");
        let dat = std::fs::read(path).expect("read BOTRONKA_DLIB_DAT");
        let onnx = convert(&dat).expect("convert");
        assert!(onnx.len() > dat.len() / 2);
        let header_end = 0x200;
        for cut in (0..header_end).chain((header_end..dat.len()).step_by(9973)) {
            assert!(parse(&dat[..cut]).is_err(), "truncated at {cut}");
        }
        let mut extra = dat.clone();
        extra.push(0);
        assert_eq!(convert(&extra), Err(ConvertError::TrailingBytes { offset: dat.len(), count: 1 }));
        // Corrupt the version headers and the input layer, and some bytes further on
        // (most of those land in weights, which any value is valid for).
        let mut corrupt = dat.clone();
        let mut built = 0;
        for i in (0..header_end).chain((header_end..dat.len()).step_by(104_729)) {
            for flip in [0x01u8, 0x80, 0xff] {
                corrupt[i] ^= flip;
                if let Ok(net) = parse(&corrupt)
                    && built < 20
                {
                    let _ = build_onnx(&corrupt, &net);
                    built += 1;
                }
                corrupt[i] ^= flip;
            }
        }
    }
}
