/* C helpers of torch_nnosc.sim, compiled once per machine (cached) and loaded with ctypes.
 * Without a C compiler the plant runs the same arithmetic in numpy instead.
 *
 * 1. nnosc_friction_passive: eq. (6) joint friction as MuJoCo's passive-force callback
 *    (mjcb_passive), so the Coulomb, stiction and Stribeck terms are computed inside every physics
 *    substep without a return to Python.  Only models that carry a custom numeric
 *    "nnosc_friction" are touched (torch_nnosc's plants add it); a callback installed before is
 *    called first.  Layout of the numeric, nv = model->nv:
 *      [v_s, coulomb_pos(nv), coulomb_neg(nv), stiction(nv), stribeck_decay(nv)]
 *    and the force added to qfrc_passive is
 *      -[coulomb(sign of qvel) + stiction exp(-decay qvel^2)] * clip(qvel / v_s, -1, 1)
 *    (sgn(qvel) for v_s = 0), the viscous part being MuJoCo's own joint damping.
 *
 * 2. nnosc_plant_step: one control period of a single simulation: check and clamp the torques,
 *    run the substeps (mj_step2 then mj_step1, so positions and velocities are current after the
 *    step), detect a diverged state, and write the quantised encoder reading.  The same
 *    operations, in the same order, as the numpy path of torch_nnosc.sim.Plant.step.
 */
#include <math.h>
#include <string.h>

#include <mujoco/mjdata.h>
#include <mujoco/mjmodel.h>

typedef void (*nnosc_mj_fn)(const mjModel*, mjData*);
static nnosc_mj_fn nnosc_previous = 0;

void nnosc_set_previous(nnosc_mj_fn fn) { nnosc_previous = fn; }

static int nnosc_find(const mjModel* m) {
  for (int i = 0; i < m->nnumeric; i++) {
    if (strcmp(m->names + m->name_numericadr[i], "nnosc_friction") == 0) return i;
  }
  return -1;
}

void nnosc_friction_passive(const mjModel* m, mjData* d) {
  if (nnosc_previous) nnosc_previous(m, d);
  int k = nnosc_find(m);
  int nv = m->nv;
  if (k < 0 || m->numeric_size[k] != 1 + 4 * nv) return;
  const mjtNum* p = m->numeric_data + m->numeric_adr[k];
  mjtNum vs = p[0];
  for (int i = 0; i < nv; i++) {
    mjtNum v = d->qvel[i];
    mjtNum dir;
    if (vs > 0) {
      dir = v / vs;
      dir = dir < -1 ? -1 : (dir > 1 ? 1 : dir);
    } else {
      dir = (mjtNum)((v > 0) - (v < 0));
    }
    mjtNum coulomb = v >= 0 ? p[1 + i] : p[1 + nv + i];
    d->qfrc_passive[i] -= (coulomb + p[1 + 2 * nv + i] * exp(-p[1 + 3 * nv + i] * v * v)) * dir;
  }
}

typedef struct {
  const mjModel* m;
  mjData* d;
  nnosc_mj_fn step1, step2;  /* mj_step1, mj_step2 of the loaded libmujoco */
  int nsub;                  /* physics substeps per control period */
  int quantize;              /* write rint(qpos / resolution) * resolution, else qpos */
  const double* limit;       /* (nu) torque limits */
  const double* resolution;  /* (nq) encoder resolution */
  double* tau_copy;          /* (nu) the last command, before saturation */
  double* q_out;             /* (nq) the reading */
} nnosc_plant;

static int nnosc_bad_count(const mjData* d) {
  return d->warning[mjWARN_BADQPOS].number + d->warning[mjWARN_BADQVEL].number +
         d->warning[mjWARN_BADQACC].number;
}

/* 0: stepped; 1: non-finite torque (nothing changed); 2: MuJoCo found a diverged state. */
int nnosc_plant_step(nnosc_plant* p, const double* tau) {
  const mjModel* m = p->m;
  mjData* d = p->d;
  int nu = m->nu;
  for (int i = 0; i < nu; i++) {
    if (!isfinite(tau[i])) return 1;
  }
  for (int i = 0; i < nu; i++) {
    double t = tau[i], lim = p->limit[i];
    p->tau_copy[i] = t;
    t = t < -lim ? -lim : t;  /* the order of np.minimum(np.maximum(tau, -limit), limit) */
    d->ctrl[i] = t > lim ? lim : t;
  }
  int bad = nnosc_bad_count(d);
  for (int k = 0; k < p->nsub; k++) {
    p->step2(m, d);
    p->step1(m, d);
  }
  if (nnosc_bad_count(d) != bad) return 2;
  for (int i = 0; i < m->nq; i++) {
    double q = d->qpos[i];
    p->q_out[i] = p->quantize ? rint(q / p->resolution[i]) * p->resolution[i] : q;
  }
  return 0;
}
