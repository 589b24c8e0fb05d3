//! A thin owner of one MuJoCo model and data with dm_control's `Physics` semantics
//! (docs/environments.md#physics-wrapper): forward with actuation disabled, the legacy step
//! sequence, and MuJoCo warnings turned into errors.
use crate::{Error, Result};
use mujoco_rs::mujoco_c::{self as c, mjData, mjModel, mjtObj, mjtSensor};
use mujoco_rs::prelude::*;
use std::ffi::CString;

const NWARN: usize = c::mjtWarning::mjNWARNING as usize;
const WARN_NAMES: [&str; NWARN] = [
    "mjWARN_INERTIA",
    "mjWARN_CONTACTFULL",
    "mjWARN_CNSTRFULL",
    "mjWARN_BADQPOS",
    "mjWARN_BADQVEL",
    "mjWARN_BADQACC",
    "mjWARN_BADCTRL",
];

/// The last text MuJoCo warned with. dm_control routes MuJoCo's warnings to its logger; here they
/// are kept (not printed) so a CLI error stays one line, and quoted in physics errors.
static LAST_WARNING: std::sync::Mutex<String> = std::sync::Mutex::new(String::new());

/// # Safety
/// MuJoCo calls it with a NUL-terminated message (or null).
unsafe extern "C" fn keep_warning(msg: *const std::os::raw::c_char) {
    if !msg.is_null() {
        let text = std::ffi::CStr::from_ptr(msg).to_string_lossy();
        if let Ok(mut w) = LAST_WARNING.lock() {
            w.clear();
            w.push_str(text.trim());
        }
    }
}

/// Installs [`keep_warning`] as MuJoCo's (process-wide) warning callback, once.
fn quiet_warnings() {
    static ONCE: std::sync::Once = std::sync::Once::new();
    // SAFETY: written once, before this crate loads any model.
    ONCE.call_once(|| unsafe { c::mju_user_warning = Some(keep_warning) });
}

/// The last MuJoCo warning text (e.g. cheetah's `settotalmass` deprecation at load).
pub fn last_warning() -> String {
    LAST_WARNING.lock().map(|w| w.clone()).unwrap_or_default()
}

pub struct Physics {
    data: MjData<Box<MjModel>>,
}

/// A read-only view of `n` numbers at MuJoCo pointer `p`.
///
/// # Safety
/// `p` must point at `n` valid values that outlive the returned slice.
unsafe fn view<'a, T>(p: *const T, n: usize) -> &'a [T] {
    if n == 0 {
        &[]
    } else {
        std::slice::from_raw_parts(p, n)
    }
}

/// # Safety
/// As [`view`], and nothing else may alias the values while the slice lives.
unsafe fn view_mut<'a, T>(p: *mut T, n: usize) -> &'a mut [T] {
    if n == 0 {
        &mut []
    } else {
        std::slice::from_raw_parts_mut(p, n)
    }
}

impl Physics {
    /// Loads `suite/<domain>.xml` by path, which compiles byte-identically to dm_control's
    /// string-plus-assets load (docs/environments.md#model-loading), then runs the
    /// construction-time forward.
    pub fn load(domain: &str) -> Result<Physics> {
        quiet_warnings();
        let path = super::domain_xml(domain)?;
        let model =
            MjModel::from_xml(&path).map_err(|e| Error::Env(format!("{}: {e}", path.display())))?;
        let mut p = Physics {
            data: MjData::new(Box::new(model)),
        };
        p.forward()?;
        Ok(p)
    }

    /// Loads `suite/<domain>.xml` into an `MjSpec`, applies `edit` and compiles: dm_control's edits
    /// of a model's XML text (quadruped's floor size, its removed walls, ball and sensors), made on
    /// the parsed model instead, compile to the same MJB (docs/environments.md#quadruped).
    pub fn load_edited(
        domain: &str,
        edit: impl FnOnce(&mut MjSpec) -> Result<()>,
    ) -> Result<Physics> {
        quiet_warnings();
        let path = super::domain_xml(domain)?;
        let err = |e: MjEditError| Error::Env(format!("{}: {e}", path.display()));
        let mut spec = MjSpec::from_xml(&path).map_err(err)?;
        edit(&mut spec)?;
        let model = spec.compile().map_err(err)?;
        let mut p = Physics {
            data: MjData::new(Box::new(model)),
        };
        p.forward()?;
        Ok(p)
    }

    pub fn m(&self) -> &mjModel {
        self.data.model().ffi()
    }

    pub fn d(&self) -> &mjData {
        self.data.ffi()
    }

    fn ptrs(&mut self) -> (*const mjModel, *mut mjData) {
        let m = self.data.model().ffi() as *const mjModel;
        // SAFETY: the pointer is only handed to MuJoCo calls while `self` is mutably borrowed.
        let d = unsafe { self.data.ffi_mut() } as *mut mjData;
        (m, d)
    }

    /// Mutable model, for the task-time edits dm_control makes (target placement, damping, colours).
    pub(crate) fn m_mut(&mut self) -> &mut mjModel {
        // SAFETY: only array contents are edited, never sizes or addresses.
        unsafe { self.data.model_mut().ffi_mut() }
    }

    pub(crate) fn data(&self) -> &MjData<Box<MjModel>> {
        &self.data
    }

    /// The wrapped data, for mujoco-rs APIs that take it (the renderer's scene update).
    pub(crate) fn data_mut(&mut self) -> &mut MjData<Box<MjModel>> {
        &mut self.data
    }

    pub(crate) fn d_mut(&mut self) -> &mut mjData {
        // SAFETY: mjData stays consistent with the unchanged model.
        unsafe { self.data.ffi_mut() }
    }

    pub fn nq(&self) -> usize {
        self.m().nq as usize
    }
    pub fn nv(&self) -> usize {
        self.m().nv as usize
    }
    pub fn nu(&self) -> usize {
        self.m().nu as usize
    }
    pub fn na(&self) -> usize {
        self.m().na as usize
    }

    /// `n` values of an mjData array (`n` being the count the model gives that array).
    fn data_array<T>(&self, at: impl FnOnce(&mjData) -> *mut T, n: usize) -> &[T] {
        // SAFETY: mjData's arrays hold their model-given counts for the data's lifetime.
        unsafe { view(at(self.d()), n) }
    }
    /// As [`Physics::data_array`], writable.
    fn data_array_mut<T>(&mut self, at: impl FnOnce(&mjData) -> *mut T, n: usize) -> &mut [T] {
        let p = at(self.d_mut());
        // SAFETY: as data_array; `&mut self` keeps every other view of the data away meanwhile.
        unsafe { view_mut(p, n) }
    }

    pub fn qpos(&self) -> &[f64] {
        self.data_array(|d| d.qpos, self.nq())
    }
    pub fn qpos_mut(&mut self) -> &mut [f64] {
        self.data_array_mut(|d| d.qpos, self.nq())
    }
    pub fn qvel(&self) -> &[f64] {
        self.data_array(|d| d.qvel, self.nv())
    }
    pub fn qvel_mut(&mut self) -> &mut [f64] {
        self.data_array_mut(|d| d.qvel, self.nv())
    }
    pub fn act(&self) -> &[f64] {
        self.data_array(|d| d.act, self.na())
    }
    pub fn act_mut(&mut self) -> &mut [f64] {
        self.data_array_mut(|d| d.act, self.na())
    }
    pub fn ctrl(&self) -> &[f64] {
        self.data_array(|d| d.ctrl, self.nu())
    }
    pub fn ctrl_mut(&mut self) -> &mut [f64] {
        self.data_array_mut(|d| d.ctrl, self.nu())
    }
    pub fn qacc_warmstart_mut(&mut self) -> &mut [f64] {
        self.data_array_mut(|d| d.qacc_warmstart, self.nv())
    }
    pub fn qacc_warmstart(&self) -> &[f64] {
        self.data_array(|d| d.qacc_warmstart, self.nv())
    }
    pub fn sensordata(&self) -> &[f64] {
        self.data_array(|d| d.sensordata, self.m().nsensordata as usize)
    }
    pub fn xpos(&self, body: usize) -> [f64; 3] {
        let v = self.data_array(|d| d.xpos, 3 * self.m().nbody as usize);
        [v[3 * body], v[3 * body + 1], v[3 * body + 2]]
    }
    /// `xipos[body]`: the body's centre of mass in world coordinates.
    pub fn xipos(&self, body: usize) -> [f64; 3] {
        let v = self.data_array(|d| d.xipos, 3 * self.m().nbody as usize);
        [v[3 * body], v[3 * body + 1], v[3 * body + 2]]
    }
    pub fn xmat(&self, body: usize) -> &[f64] {
        let v = self.data_array(|d| d.xmat, 9 * self.m().nbody as usize);
        &v[9 * body..9 * body + 9]
    }
    pub fn geom_xpos(&self, geom: usize) -> [f64; 3] {
        let v = self.geom_xpos_all();
        [v[3 * geom], v[3 * geom + 1], v[3 * geom + 2]]
    }
    /// Every geom's world position, 3 per geom (what the renderer draws from).
    pub fn geom_xpos_all(&self) -> &[f64] {
        self.data_array(|d| d.geom_xpos, 3 * self.m().ngeom as usize)
    }
    /// Every camera's world position, 3 per camera.
    pub fn cam_xpos_all(&self) -> &[f64] {
        self.data_array(|d| d.cam_xpos, 3 * self.m().ncam as usize)
    }
    /// Every camera's world orientation, 9 per camera.
    pub fn cam_xmat_all(&self) -> &[f64] {
        self.data_array(|d| d.cam_xmat, 9 * self.m().ncam as usize)
    }
    pub fn site_xpos(&self, site: usize) -> [f64; 3] {
        let v = self.data_array(|d| d.site_xpos, 3 * self.m().nsite as usize);
        [v[3 * site], v[3 * site + 1], v[3 * site + 2]]
    }
    /// `xanchor[j]`: joint `j`'s anchor in world coordinates.
    pub fn xanchor(&self, j: usize) -> [f64; 3] {
        let v = self.data_array(|d| d.xanchor, 3 * self.m().njnt as usize);
        [v[3 * j], v[3 * j + 1], v[3 * j + 2]]
    }
    pub fn ncon(&self) -> usize {
        self.d().ncon as usize
    }
    pub fn time(&self) -> f64 {
        self.d().time
    }
    pub fn set_time(&mut self, t: f64) {
        self.d_mut().time = t;
    }

    /// The id of a named object, or an error naming it.
    pub fn id(&self, kind: mjtObj, name: &str) -> Result<usize> {
        let cname = CString::new(name).map_err(|_| Error::Env(format!("bad name {name:?}")))?;
        // SAFETY: valid model and NUL-terminated name.
        let id = unsafe { c::mj_name2id(self.m(), kind as i32, cname.as_ptr()) };
        if id < 0 {
            Err(Error::Env(format!(
                "no {kind:?} named '{name}' in the model"
            )))
        } else {
            Ok(id as usize)
        }
    }

    /// Address of a named sensor's first value in `sensordata`.
    pub fn sensor_adr(&self, name: &str) -> Result<usize> {
        let id = self.id(mjtObj::mjOBJ_SENSOR, name)?;
        let m = self.m();
        Ok(self.model_row(m.sensor_adr, m.nsensor, 1, id)[0] as usize)
    }

    /// Every sensor whose type is one of `types`, in id order: (first address in `sensordata`,
    /// dimension). dm_control's `np.isin(model.sensor_type, types)` selection.
    pub fn sensors_of_type(&self, types: &[mjtSensor]) -> Vec<(usize, usize)> {
        let m = self.m();
        (0..m.nsensor as usize)
            .filter(|&s| {
                let ty = self.model_row(m.sensor_type, m.nsensor, 1, s)[0];
                types.iter().any(|&t| t as i32 == ty)
            })
            .map(|s| {
                let adr = self.model_row(m.sensor_adr, m.nsensor, 1, s)[0] as usize;
                let dim = self.model_row(m.sensor_dim, m.nsensor, 1, s)[0] as usize;
                (adr, dim)
            })
            .collect()
    }

    /// dm_control's action spec: each actuator's ctrlrange, (-inf, inf) where it is not limited.
    pub fn action_bounds(&self) -> (Vec<f64>, Vec<f64>) {
        let m = self.m();
        (0..self.nu())
            .map(|a| {
                let limited = self.model_row(m.actuator_ctrllimited, m.nu, 1, a)[0];
                let r = self.model_row(m.actuator_ctrlrange, m.nu, 2, a);
                if limited {
                    (r[0], r[1])
                } else {
                    (f64::NEG_INFINITY, f64::INFINITY)
                }
            })
            .unzip()
    }

    /// Row `id` (`width` values) of a model array of `rows` rows; panics past the last row.
    fn model_row<T>(&self, p: *const T, rows: i64, width: usize, id: usize) -> &[T] {
        assert!(id < rows as usize, "model row {id} of {rows}");
        // SAFETY: a compiled model's per-object arrays hold rows x width values for its lifetime.
        let all = unsafe { view(p, rows as usize * width) };
        &all[id * width..(id + 1) * width]
    }

    /// As [`Physics::model_row`], writable (array contents only; sizes never change).
    fn model_row_mut<T>(
        &mut self,
        at: impl FnOnce(&mut mjModel) -> (*mut T, i64),
        width: usize,
        id: usize,
    ) -> &mut [T] {
        let (p, rows) = at(self.m_mut());
        assert!(id < rows as usize, "model row {id} of {rows}");
        // SAFETY: as model_row; `&mut self` keeps every other view of the model away meanwhile.
        let all = unsafe { view_mut(p, rows as usize * width) };
        &mut all[id * width..(id + 1) * width]
    }

    /// `jnt_qposadr[j]`: where joint `j`'s coordinates start in qpos.
    pub fn jnt_qposadr(&self, j: usize) -> usize {
        let m = self.m();
        self.model_row(m.jnt_qposadr, m.njnt, 1, j)[0] as usize
    }
    /// `jnt_dofadr[j]`: where joint `j`'s degrees of freedom start in qvel.
    pub fn jnt_dofadr(&self, j: usize) -> usize {
        let m = self.m();
        self.model_row(m.jnt_dofadr, m.njnt, 1, j)[0] as usize
    }
    /// `jnt_type[j]` (an `mjtJoint` value).
    pub fn jnt_type(&self, j: usize) -> i32 {
        let m = self.m();
        self.model_row(m.jnt_type, m.njnt, 1, j)[0]
    }
    /// `jnt_limited[j]`.
    pub fn jnt_limited(&self, j: usize) -> bool {
        let m = self.m();
        self.model_row(m.jnt_limited, m.njnt, 1, j)[0]
    }
    /// `jnt_range[j]`: (low, high).
    pub fn jnt_range(&self, j: usize) -> (f64, f64) {
        let m = self.m();
        let r = self.model_row(m.jnt_range, m.njnt, 2, j);
        (r[0], r[1])
    }
    /// `site_size[s]`.
    pub fn site_size(&self, s: usize) -> [f64; 3] {
        let m = self.m();
        self.model_row(m.site_size, m.nsite, 3, s)
            .try_into()
            .unwrap()
    }
    /// `geom_size[g]`.
    pub fn geom_size(&self, g: usize) -> [f64; 3] {
        let m = self.m();
        self.model_row(m.geom_size, m.ngeom, 3, g)
            .try_into()
            .unwrap()
    }
    /// `geom_size[g]`, writable (the edit persists in the model, as dm_control's does).
    pub fn geom_size_mut(&mut self, g: usize) -> &mut [f64] {
        self.model_row_mut(|m| (m.geom_size, m.ngeom), 3, g)
    }
    /// `geom_pos[g]`, writable.
    pub fn geom_pos_mut(&mut self, g: usize) -> &mut [f64] {
        self.model_row_mut(|m| (m.geom_pos, m.ngeom), 3, g)
    }
    /// `site_pos[s]`, writable.
    pub fn site_pos_mut(&mut self, s: usize) -> &mut [f64] {
        self.model_row_mut(|m| (m.site_pos, m.nsite), 3, s)
    }
    /// `site_size[s]`, writable.
    pub fn site_size_mut(&mut self, s: usize) -> &mut [f64] {
        self.model_row_mut(|m| (m.site_size, m.nsite), 3, s)
    }
    /// `site_rgba[s]`, writable.
    pub fn site_rgba_mut(&mut self, s: usize) -> &mut [f32] {
        self.model_row_mut(|m| (m.site_rgba, m.nsite), 4, s)
    }
    /// `dof_damping[d]`, writable.
    pub fn dof_damping_mut(&mut self, d: usize) -> &mut f64 {
        &mut self.model_row_mut(|m| (m.dof_damping, m.nv), 1, d)[0]
    }

    fn warnings(&self) -> [i32; NWARN] {
        std::array::from_fn(|i| self.d().warning[i].number)
    }

    /// dm_control's `check_invalid_state`: any warning counter that grew is a physics error.
    fn check(&self, before: &[i32; NWARN]) -> Result<()> {
        let after = self.warnings();
        if after.iter().zip(before).any(|(a, b)| a > b) {
            let names: Vec<&str> = (0..NWARN)
                .filter(|&i| after[i] > before[i])
                .map(|i| WARN_NAMES[i])
                .collect();
            return Err(Error::Physics(format!(
                "MuJoCo warning {} at time {} ({})",
                names.join(", "),
                self.time(),
                last_warning()
            )));
        }
        Ok(())
    }

    /// `mj_forward` with actuation disabled (the flag is saved and restored around the call).
    pub fn forward(&mut self) -> Result<()> {
        let before = self.warnings();
        let saved = self.m().opt.disableflags;
        self.m_mut().opt.disableflags = saved | c::mjtDisableBit::mjDSBL_ACTUATION as i32;
        let (m, d) = self.ptrs();
        // SAFETY: valid model and data of that model.
        unsafe { c::mj_forward(m, d) };
        self.m_mut().opt.disableflags = saved;
        self.check(&before)
    }

    /// `mj_resetData` then the actuation-free forward.
    pub fn reset(&mut self) -> Result<()> {
        let (m, d) = self.ptrs();
        // SAFETY: valid model and data of that model.
        unsafe { c::mj_resetData(m, d) };
        self.forward()
    }

    /// dm_control's legacy `step(n)`: non-RK4 `mj_step2, mj_step x (n-1)`, RK4 `mj_step x n`,
    /// then `mj_step1` so position/velocity quantities match the new state. The leading `mj_step2`
    /// uses whatever stage the last forward/step1 left (cheetah's settling depends on this).
    pub fn step(&mut self, n: usize) -> Result<()> {
        let before = self.warnings();
        let rk4 = self.m().opt.integrator == c::mjtIntegrator::mjINT_RK4 as i32;
        let (m, d) = self.ptrs();
        // SAFETY: valid model and data of that model.
        unsafe {
            if rk4 {
                for _ in 0..n {
                    c::mj_step(m, d);
                }
            } else {
                c::mj_step2(m, d);
                for _ in 1..n {
                    c::mj_step(m, d);
                }
            }
            c::mj_step1(m, d);
        }
        self.check(&before)
    }

    /// The compiled model as MuJoCo's MJB bytes (for model-parity checks).
    pub fn mjb(&self) -> Vec<u8> {
        let mut buf = vec![0u8; self.data.model().size()];
        self.data
            .model()
            .save_to_buffer(&mut buf)
            .expect("buffer sized by mj_sizeModel");
        buf
    }
}
