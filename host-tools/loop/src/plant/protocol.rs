//! Plant protocol v2: the bytes between `a3` and `host-tools/plant/plant.py`.
//!
//! Every message is a frame: a `u32` little-endian payload length, then the payload.
//! All numbers are little-endian; floats are IEEE-754 `f32` unless noted.
//! The exact layout is in `ARCHITECTURE.md` ("Plant protocol v1") and
//! `host-tools/plant/README.md`; `plant.py` packs the same layouts with `struct`.
//!
//! Both directions are encoded *and* decoded here, so a test can pin the layout
//! without the simulator.
use thiserror::Error;

/// Version carried in the hello frame; bump on any layout change.
/// v2 = v1 + the HDF5 and state-replay ops (5–9) of `a3 import`.
pub const VERSION: u16 = 2;
/// First four bytes of the hello frame.
pub const MAGIC: [u8; 4] = *b"A3PL";
/// Largest frame either side accepts (a 64×64 observation is ~12.6 KB).
pub const MAX_FRAME: usize = 1 << 22;
/// Arm joints of the Panda (the runtime's count).
pub use a3rnn_runtime::units::ARM_JOINTS;
/// Bytes of an observation before the image.
pub const OBS_FIXED_BYTES: usize = 4 + 8 + 79 * 4 + 1 + 4;

const OP_RESET: u8 = 1;
const OP_STEP: u8 = 2;
const OP_OBSERVE: u8 = 3;
const OP_QUIT: u8 = 4;
const OP_H5_TREE: u8 = 5;
const OP_H5_ATTR: u8 = 6;
const OP_H5_READ: u8 = 7;
const OP_LOAD_MODEL: u8 = 8;
const OP_SET_STATE: u8 = 9;
const DTYPE_F64: u8 = 0;
const DTYPE_U8: u8 = 1;
const STATUS_OK: u8 = 0;
const STATUS_ERR: u8 = 1;
const FLAG_RENDER: u8 = 1;

/// A payload that does not follow the layout.
#[derive(Debug, Error, PartialEq)]
pub enum ProtocolError {
    /// Fewer bytes than the layout needs.
    #[error("plant protocol: {what} truncated (needs {need} bytes, got {got})")]
    Truncated {
        /// Which message.
        what: &'static str,
        /// Bytes the layout needs.
        need: usize,
        /// Bytes present.
        got: usize,
    },
    /// More bytes than the layout has.
    #[error("plant protocol: {what} has {extra} trailing bytes")]
    Trailing {
        /// Which message.
        what: &'static str,
        /// Bytes left over.
        extra: usize,
    },
    /// The hello frame does not start with `A3PL`.
    #[error("plant protocol: bad magic {0:?} (expected \"A3PL\"): is this really plant.py?")]
    BadMagic([u8; 4]),
    /// The plant speaks another version.
    #[error("plant protocol: plant speaks v{got}, this a3 speaks v{VERSION}: update host-tools/plant/plant.py or a3")]
    Version {
        /// Version the plant announced.
        got: u16,
    },
    /// An unknown request op code.
    #[error("plant protocol: unknown op {0}")]
    UnknownOp(u8),
    /// An unknown status byte.
    #[error("plant protocol: unknown status {0}")]
    UnknownStatus(u8),
    /// The image size does not match its pixel bytes.
    #[error("plant protocol: image {w}×{h} needs {need} bytes, got {got}")]
    ImageSize {
        /// Width.
        w: u16,
        /// Height.
        h: u16,
        /// Bytes `w·h·3`.
        need: usize,
        /// Bytes present.
        got: usize,
    },
    /// An HDF5 array reply with an unknown element type.
    #[error("plant protocol: unknown array dtype {0}")]
    UnknownDtype(u8),
    /// A string field that is not UTF-8.
    #[error("plant protocol: {0} is not UTF-8")]
    NotUtf8(&'static str),
    /// A frame longer than [`MAX_FRAME`].
    #[error("plant protocol: frame of {0} bytes exceeds the {MAX_FRAME}-byte limit")]
    TooLong(usize),
}

/// A request from the host.
#[derive(Clone, Debug, PartialEq)]
pub enum Request {
    /// Reset the episode (`hard_reset=False`), seed the env's RNG, place the cube.
    Reset {
        /// Cube centre (x, y) on the table, metres, world frame.
        cube_xy: [f32; 2],
        /// Cube rotation about z, radians.
        yaw: f32,
        /// Seed of the environment RNG (robot initialisation noise).
        seed: u64,
        /// Render the camera into the observation.
        render: bool,
    },
    /// Hold absolute joint targets and a gripper command for `repeat` control steps.
    Step {
        /// Absolute joint position targets, radians.
        targets: [f32; ARM_JOINTS],
        /// Gripper command in [0, 1]: 0 open, 1 closed (robosuite's −1…1 is `2g − 1`).
        gripper: f32,
        /// Control steps (each `1/control_freq` s) to hold the command; ≥ 1.
        repeat: u16,
        /// Render the camera into the observation.
        render: bool,
    },
    /// Observe without stepping.
    Observe {
        /// Render the camera into the observation.
        render: bool,
    },
    /// End the plant process.
    Quit,
    /// The node tree of the HDF5 file at `path`, as JSON (`[{path, kind, shape?, dtype?, attrs}]`).
    H5Tree {
        /// The file, as the plant process sees it (absolute).
        path: String,
    },
    /// One attribute of a node (`""` = the root), as JSON.
    H5Attr {
        /// The file.
        path: String,
        /// The group or dataset.
        node: String,
        /// The attribute's name.
        name: String,
    },
    /// Rows `start .. start + count` of a dataset (all of a scalar one) as an [`H5Array`].
    H5Read {
        /// The file.
        path: String,
        /// The dataset.
        node: String,
        /// First row.
        start: u32,
        /// Rows wanted (fewer come back at the end of the dataset).
        count: u32,
    },
    /// Rebuild the simulator from a demonstration's MuJoCo model XML (robosuite's
    /// playback: `edit_model_xml`, `reset_from_xml_string`); answered with a [`ModelInfo`].
    LoadModel {
        /// The model XML (robosuite's `model_file`).
        xml: String,
    },
    /// Set the flattened MuJoCo state `[time, qpos…, qvel…]` (robosuite's
    /// `set_state_from_flattened`, then `forward`) and observe.
    SetState {
        /// The state, f64 as stored.
        state: Vec<f64>,
        /// Render the camera into the observation.
        render: bool,
    },
}

/// Rows of an HDF5 dataset: `u8` as stored, every other type as `f64`.
#[derive(Clone, Debug, PartialEq)]
pub enum H5Data {
    /// 64-bit floats (what states, actions and joint observations are).
    F64(Vec<f64>),
    /// Bytes (what images are).
    U8(Vec<u8>),
}

/// A slice of an HDF5 dataset: its shape and its elements in row-major order.
#[derive(Clone, Debug, PartialEq)]
pub struct H5Array {
    /// The slice's shape (the first axis the rows read).
    pub shape: Vec<u32>,
    /// The elements.
    pub data: H5Data,
}

/// The sizes of a loaded model, for checking states against it.
#[derive(Clone, Debug, PartialEq)]
pub struct ModelInfo {
    /// Generalised coordinates.
    pub nq: u32,
    /// Degrees of freedom.
    pub nv: u32,
    /// Actuator activations (robosuite's flattened states need 0).
    pub na: u32,
    /// The loaded model's cube half sizes, metres.
    pub cube_half: [f32; 3],
}

impl ModelInfo {
    /// Numbers in one flattened state of this model: time, qpos, qvel.
    pub fn state_len(&self) -> usize {
        1 + self.nq as usize + self.nv as usize
    }

    /// Body of the load-model reply (the plant's side).
    pub fn encode(&self) -> Vec<u8> {
        let mut out = Vec::with_capacity(24);
        for v in [self.nq, self.nv, self.na] {
            out.extend_from_slice(&v.to_le_bytes());
        }
        put_f32s(&mut out, &self.cube_half);
        out
    }

    /// Parse the load-model reply `<III3f>`.
    pub fn decode(b: &[u8]) -> Result<Self, ProtocolError> {
        let mut r = Rd::new(b, "model info");
        let m = ModelInfo {
            nq: r.u32()?,
            nv: r.u32()?,
            na: r.u32()?,
            cube_half: r.f32s()?,
        };
        r.end()?;
        Ok(m)
    }
}

impl H5Array {
    /// Elements in the slice.
    pub fn len(&self) -> usize {
        self.shape.iter().map(|&d| d as usize).product()
    }

    /// True when the slice holds no element.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Body of a read reply (the plant's side): `u8` dtype, `u8` ndim, `u32` × ndim, data.
    pub fn encode(&self) -> Vec<u8> {
        let mut out = Vec::new();
        out.push(match self.data {
            H5Data::F64(_) => DTYPE_F64,
            H5Data::U8(_) => DTYPE_U8,
        });
        out.push(self.shape.len() as u8);
        for d in &self.shape {
            out.extend_from_slice(&d.to_le_bytes());
        }
        match &self.data {
            H5Data::F64(v) => v
                .iter()
                .for_each(|x| out.extend_from_slice(&x.to_le_bytes())),
            H5Data::U8(v) => out.extend_from_slice(v),
        }
        out
    }

    /// Parse a read reply; the data must fill the shape exactly.
    pub fn decode(b: &[u8]) -> Result<Self, ProtocolError> {
        let mut r = Rd::new(b, "hdf5 array");
        let dtype = r.u8()?;
        let ndim = r.u8()? as usize;
        let mut shape = Vec::with_capacity(ndim);
        for _ in 0..ndim {
            shape.push(r.u32()?);
        }
        let n: usize = shape.iter().map(|&d| d as usize).product();
        let data = match dtype {
            DTYPE_F64 => H5Data::F64(
                r.bytes(n * 8)?
                    .chunks_exact(8)
                    .map(|c| f64::from_le_bytes(c.try_into().expect("8 bytes")))
                    .collect(),
            ),
            DTYPE_U8 => H5Data::U8(r.bytes(n)?.to_vec()),
            d => return Err(ProtocolError::UnknownDtype(d)),
        };
        r.end()?;
        Ok(H5Array { shape, data })
    }
}

/// What the plant announces once its environment exists.
#[derive(Clone, Debug, PartialEq)]
pub struct Hello {
    /// Camera width, pixels.
    pub img_w: u16,
    /// Camera height, pixels.
    pub img_h: u16,
    /// Control steps per second.
    pub control_freq: f32,
    /// Joint-position controller stiffness.
    pub kp: f32,
    /// Height of the table top, metres.
    pub table_z: f32,
    /// Half sizes of the cube, metres.
    pub cube_half: [f32; 3],
    /// Arm joints the controller drives.
    pub n_joints: u32,
    /// Versions of robosuite, mujoco and the GL backend, for the record.
    pub software: String,
}

/// One upright RGB camera frame (row 0 = top, HWC, u8).
#[derive(Clone, Debug, PartialEq)]
pub struct Image {
    /// Width, pixels.
    pub w: u16,
    /// Height, pixels.
    pub h: u16,
    /// `w·h·3` bytes.
    pub data: Vec<u8>,
}

/// The plant's state after a reset or step.
#[derive(Clone, Debug, PartialEq)]
pub struct Observation {
    /// Steps since the last reset.
    pub tick: u32,
    /// Simulation time, seconds (f64 on the wire).
    pub sim_time: f64,
    /// Arm joint angles, radians.
    pub joints: [f32; ARM_JOINTS],
    /// Arm joint velocities, rad/s.
    pub joint_vel: [f32; ARM_JOINTS],
    /// Finger joint positions, metres.
    pub fingers: [f32; 2],
    /// Cube centre, world frame, metres.
    pub cube_pos: [f32; 3],
    /// Cube orientation, quaternion (x, y, z, w).
    pub cube_quat: [f32; 4],
    /// Cube centre projected into the image: (column, row), pixel centres at
    /// integers, row 0 = top. Ground truth for attention metrics only.
    pub cube_px: [f32; 2],
    /// Grip site position, world frame, metres.
    pub ee_pos: [f32; 3],
    /// Grip site orientation, 3×3 row-major (columns = site axes in world).
    pub ee_rot: [f32; 9],
    /// Grip site Jacobian over the arm joints, 6×7 row-major: rows 0–2 linear, 3–5 angular.
    pub jacobian: [f32; 6 * ARM_JOINTS],
    /// The Lift task's success flag (cube above the table by 4 cm).
    pub success: bool,
    /// The camera frame, when requested.
    pub image: Option<Image>,
}

/// Little-endian cursor over a payload; every read is bounds-checked.
struct Rd<'a> {
    b: &'a [u8],
    at: usize,
    what: &'static str,
}

impl<'a> Rd<'a> {
    fn new(b: &'a [u8], what: &'static str) -> Self {
        Rd { b, at: 0, what }
    }
    fn need(&self, n: usize) -> Result<(), ProtocolError> {
        if self.b.len() < self.at + n {
            return Err(ProtocolError::Truncated {
                what: self.what,
                need: self.at + n,
                got: self.b.len(),
            });
        }
        Ok(())
    }
    fn bytes(&mut self, n: usize) -> Result<&'a [u8], ProtocolError> {
        self.need(n)?;
        let s = &self.b[self.at..self.at + n];
        self.at += n;
        Ok(s)
    }
    fn arr<const N: usize>(&mut self) -> Result<[u8; N], ProtocolError> {
        let mut a = [0u8; N];
        a.copy_from_slice(self.bytes(N)?);
        Ok(a)
    }
    fn u8(&mut self) -> Result<u8, ProtocolError> {
        Ok(self.arr::<1>()?[0])
    }
    fn u16(&mut self) -> Result<u16, ProtocolError> {
        Ok(u16::from_le_bytes(self.arr()?))
    }
    fn u32(&mut self) -> Result<u32, ProtocolError> {
        Ok(u32::from_le_bytes(self.arr()?))
    }
    fn u64(&mut self) -> Result<u64, ProtocolError> {
        Ok(u64::from_le_bytes(self.arr()?))
    }
    fn f32(&mut self) -> Result<f32, ProtocolError> {
        Ok(f32::from_le_bytes(self.arr()?))
    }
    fn f64(&mut self) -> Result<f64, ProtocolError> {
        Ok(f64::from_le_bytes(self.arr()?))
    }
    fn f32s<const N: usize>(&mut self) -> Result<[f32; N], ProtocolError> {
        let mut a = [0f32; N];
        for v in &mut a {
            *v = self.f32()?;
        }
        Ok(a)
    }
    fn string(&mut self) -> Result<String, ProtocolError> {
        let n = self.u32()? as usize;
        let b = self.bytes(n)?;
        String::from_utf8(b.to_vec()).map_err(|_| ProtocolError::NotUtf8(self.what))
    }
    fn rest(&mut self) -> &'a [u8] {
        let s = &self.b[self.at..];
        self.at = self.b.len();
        s
    }
    fn end(&self) -> Result<(), ProtocolError> {
        if self.at != self.b.len() {
            return Err(ProtocolError::Trailing {
                what: self.what,
                extra: self.b.len() - self.at,
            });
        }
        Ok(())
    }
}

fn put_f32s(out: &mut Vec<u8>, v: &[f32]) {
    for x in v {
        out.extend_from_slice(&x.to_le_bytes());
    }
}

fn put_str(out: &mut Vec<u8>, s: &str) {
    out.extend_from_slice(&(s.len() as u32).to_le_bytes());
    out.extend_from_slice(s.as_bytes());
}

fn flags(render: bool) -> u8 {
    if render {
        FLAG_RENDER
    } else {
        0
    }
}

impl Request {
    /// The payload of this request (without the length prefix).
    pub fn encode(&self) -> Vec<u8> {
        let mut out = Vec::with_capacity(48);
        match self {
            Request::Reset {
                cube_xy,
                yaw,
                seed,
                render,
            } => {
                out.push(OP_RESET);
                put_f32s(&mut out, cube_xy);
                put_f32s(&mut out, &[*yaw]);
                out.extend_from_slice(&seed.to_le_bytes());
                out.push(flags(*render));
            }
            Request::Step {
                targets,
                gripper,
                repeat,
                render,
            } => {
                out.push(OP_STEP);
                put_f32s(&mut out, targets);
                put_f32s(&mut out, &[*gripper]);
                out.extend_from_slice(&repeat.to_le_bytes());
                out.push(flags(*render));
            }
            Request::Observe { render } => {
                out.push(OP_OBSERVE);
                out.push(flags(*render));
            }
            Request::Quit => out.push(OP_QUIT),
            Request::H5Tree { path } => {
                out.push(OP_H5_TREE);
                put_str(&mut out, path);
            }
            Request::H5Attr { path, node, name } => {
                out.push(OP_H5_ATTR);
                for s in [path, node, name] {
                    put_str(&mut out, s);
                }
            }
            Request::H5Read {
                path,
                node,
                start,
                count,
            } => {
                out.push(OP_H5_READ);
                put_str(&mut out, path);
                put_str(&mut out, node);
                out.extend_from_slice(&start.to_le_bytes());
                out.extend_from_slice(&count.to_le_bytes());
            }
            Request::LoadModel { xml } => {
                out.push(OP_LOAD_MODEL);
                put_str(&mut out, xml);
            }
            Request::SetState { state, render } => {
                out.push(OP_SET_STATE);
                out.push(flags(*render));
                state
                    .iter()
                    .for_each(|x| out.extend_from_slice(&x.to_le_bytes()));
            }
        }
        out
    }

    /// Parse a request payload (the plant's side of [`Request::encode`]).
    pub fn decode(b: &[u8]) -> Result<Self, ProtocolError> {
        let mut r = Rd::new(b, "request");
        let req = match r.u8()? {
            OP_RESET => Request::Reset {
                cube_xy: r.f32s()?,
                yaw: r.f32()?,
                seed: r.u64()?,
                render: r.u8()? & FLAG_RENDER != 0,
            },
            OP_STEP => Request::Step {
                targets: r.f32s()?,
                gripper: r.f32()?,
                repeat: r.u16()?,
                render: r.u8()? & FLAG_RENDER != 0,
            },
            OP_OBSERVE => Request::Observe {
                render: r.u8()? & FLAG_RENDER != 0,
            },
            OP_QUIT => Request::Quit,
            OP_H5_TREE => Request::H5Tree { path: r.string()? },
            OP_H5_ATTR => Request::H5Attr {
                path: r.string()?,
                node: r.string()?,
                name: r.string()?,
            },
            OP_H5_READ => Request::H5Read {
                path: r.string()?,
                node: r.string()?,
                start: r.u32()?,
                count: r.u32()?,
            },
            OP_LOAD_MODEL => Request::LoadModel { xml: r.string()? },
            OP_SET_STATE => {
                let render = r.u8()? & FLAG_RENDER != 0;
                let rest = r.rest();
                if !rest.len().is_multiple_of(8) {
                    return Err(ProtocolError::Trailing {
                        what: "set-state request",
                        extra: rest.len() % 8,
                    });
                }
                let state = rest
                    .chunks_exact(8)
                    .map(|c| f64::from_le_bytes(c.try_into().expect("8 bytes")))
                    .collect();
                Request::SetState { state, render }
            }
            op => return Err(ProtocolError::UnknownOp(op)),
        };
        r.end()?;
        Ok(req)
    }
}

/// The plant's hello: either its environment is ready or it says why not.
#[derive(Clone, Debug, PartialEq)]
pub enum HelloFrame {
    /// Environment created.
    Ready(Hello),
    /// Start-up failed (imports, GL context, environment creation) with the plant's reason.
    Failed(String),
}

impl HelloFrame {
    /// Payload of the hello frame.
    pub fn encode(&self) -> Vec<u8> {
        let mut out = Vec::with_capacity(64);
        out.extend_from_slice(&MAGIC);
        out.extend_from_slice(&VERSION.to_le_bytes());
        match self {
            HelloFrame::Ready(h) => {
                out.push(STATUS_OK);
                out.extend_from_slice(&h.img_w.to_le_bytes());
                out.extend_from_slice(&h.img_h.to_le_bytes());
                put_f32s(&mut out, &[h.control_freq, h.kp, h.table_z]);
                put_f32s(&mut out, &h.cube_half);
                out.extend_from_slice(&h.n_joints.to_le_bytes());
                out.extend_from_slice(h.software.as_bytes());
            }
            HelloFrame::Failed(msg) => {
                out.push(STATUS_ERR);
                out.extend_from_slice(msg.as_bytes());
            }
        }
        out
    }

    /// Parse and check a hello payload (magic, version).
    pub fn decode(b: &[u8]) -> Result<Self, ProtocolError> {
        let mut r = Rd::new(b, "hello");
        let magic = r.arr::<4>()?;
        if magic != MAGIC {
            return Err(ProtocolError::BadMagic(magic));
        }
        let got = r.u16()?;
        if got != VERSION {
            return Err(ProtocolError::Version { got });
        }
        match r.u8()? {
            STATUS_OK => Ok(HelloFrame::Ready(Hello {
                img_w: r.u16()?,
                img_h: r.u16()?,
                control_freq: r.f32()?,
                kp: r.f32()?,
                table_z: r.f32()?,
                cube_half: r.f32s()?,
                n_joints: r.u32()?,
                software: String::from_utf8_lossy(r.rest()).into_owned(),
            })),
            STATUS_ERR => Ok(HelloFrame::Failed(
                String::from_utf8_lossy(r.rest()).into_owned(),
            )),
            s => Err(ProtocolError::UnknownStatus(s)),
        }
    }
}

/// A reply to a request: the body on success, the plant's message on failure.
#[derive(Clone, Debug, PartialEq)]
pub enum Reply<'a> {
    /// The request worked; its body (an observation, or empty for quit).
    Ok(&'a [u8]),
    /// The plant refused or failed the request, with its reason.
    Err(String),
}

impl<'a> Reply<'a> {
    /// Split a reply payload into status and body.
    pub fn decode(b: &'a [u8]) -> Result<Self, ProtocolError> {
        let mut r = Rd::new(b, "reply");
        match r.u8()? {
            STATUS_OK => Ok(Reply::Ok(r.rest())),
            STATUS_ERR => Ok(Reply::Err(String::from_utf8_lossy(r.rest()).into_owned())),
            s => Err(ProtocolError::UnknownStatus(s)),
        }
    }

    /// Payload of this reply.
    pub fn encode(&self) -> Vec<u8> {
        match self {
            Reply::Ok(body) => [&[STATUS_OK][..], body].concat(),
            Reply::Err(msg) => [&[STATUS_ERR][..], msg.as_bytes()].concat(),
        }
    }
}

impl Observation {
    /// Body of an observation reply (the plant's side; used by tests and fakes).
    pub fn encode(&self) -> Vec<u8> {
        let img_len = self.image.as_ref().map_or(0, |i| i.data.len());
        let mut out = Vec::with_capacity(OBS_FIXED_BYTES + img_len);
        out.extend_from_slice(&self.tick.to_le_bytes());
        out.extend_from_slice(&self.sim_time.to_le_bytes());
        put_f32s(&mut out, &self.joints);
        put_f32s(&mut out, &self.joint_vel);
        put_f32s(&mut out, &self.fingers);
        put_f32s(&mut out, &self.cube_pos);
        put_f32s(&mut out, &self.cube_quat);
        put_f32s(&mut out, &self.cube_px);
        put_f32s(&mut out, &self.ee_pos);
        put_f32s(&mut out, &self.ee_rot);
        put_f32s(&mut out, &self.jacobian);
        out.push(u8::from(self.success));
        match &self.image {
            Some(i) => {
                out.extend_from_slice(&i.w.to_le_bytes());
                out.extend_from_slice(&i.h.to_le_bytes());
                out.extend_from_slice(&i.data);
            }
            None => out.extend_from_slice(&[0, 0, 0, 0]),
        }
        out
    }

    /// Parse an observation body.
    pub fn decode(b: &[u8]) -> Result<Self, ProtocolError> {
        let mut r = Rd::new(b, "observation");
        r.need(OBS_FIXED_BYTES)?;
        let mut o = Observation {
            tick: r.u32()?,
            sim_time: r.f64()?,
            joints: r.f32s()?,
            joint_vel: r.f32s()?,
            fingers: r.f32s()?,
            cube_pos: r.f32s()?,
            cube_quat: r.f32s()?,
            cube_px: r.f32s()?,
            ee_pos: r.f32s()?,
            ee_rot: r.f32s()?,
            jacobian: r.f32s()?,
            success: r.u8()? != 0,
            image: None,
        };
        let (w, h) = (r.u16()?, r.u16()?);
        let data = r.rest();
        let need = w as usize * h as usize * 3;
        if data.len() != need {
            return Err(ProtocolError::ImageSize {
                w,
                h,
                need,
                got: data.len(),
            });
        }
        if need > 0 {
            o.image = Some(Image {
                w,
                h,
                data: data.to_vec(),
            });
        }
        Ok(o)
    }
}

/// Prefix a payload with its length, ready to write.
pub fn frame(payload: &[u8]) -> Vec<u8> {
    let mut out = Vec::with_capacity(4 + payload.len());
    out.extend_from_slice(&(payload.len() as u32).to_le_bytes());
    out.extend_from_slice(payload);
    out
}

/// Read one frame from a byte stream. `Ok(None)` at a clean end of stream.
pub fn read_frame(r: &mut impl std::io::Read) -> std::io::Result<Option<Vec<u8>>> {
    let mut head = [0u8; 4];
    let mut got = 0;
    while got < 4 {
        let n = r.read(&mut head[got..])?;
        if n == 0 {
            if got == 0 {
                return Ok(None);
            }
            return Err(std::io::ErrorKind::UnexpectedEof.into());
        }
        got += n;
    }
    let len = u32::from_le_bytes(head) as usize;
    if len > MAX_FRAME {
        return Err(std::io::Error::new(
            std::io::ErrorKind::InvalidData,
            ProtocolError::TooLong(len),
        ));
    }
    let mut body = vec![0u8; len];
    r.read_exact(&mut body)?;
    Ok(Some(body))
}
