/* The plausibility judge's usual case, compiled (issue 15: the gate's cost per state; docs/plausibility.md).
 *
 * protocol.plausible.PlausibilityTracker.check_many judges every state the station's storage worker
 * and the agents receive. Almost all of them are the usual case: a known UAV with no candidate track,
 * a newer state on its baseline's clock, plausibly following it. In CPython that case costs ~1 us a
 * state, most of it reading attributes and boxing floats; here it reads the fields of the two states
 * and of the track at their slot offsets and compares doubles.
 *
 * usual(states, start, received_s, tracks, limits, default) walks states[start:] in order and takes
 * each state that is the usual case and passes every rule (the track follows it, exactly as
 * check_many's inlined Python does); it returns the index of the first state it did not take
 * (len(states) when it took them all). The caller judges that one the whole way and calls again
 * from the next index, so states are judged in arrival order whatever path each takes. "Did not
 * take" is never a verdict: the whole way decides. Anything this code does not recognise (another
 * type, an int where a float is expected, a value out of int64, a NaN) is handed over the same way.
 *
 * Every expression is the Python one of plausible.py with the same IEEE operations in the same
 * order (an int stamp difference converted to double, then times 1e-9; Python's float modulo), so
 * both paths take exactly the same states: tests/unit/protocol/test_protocol_plausible_compiled.py
 * checks that on random streams.
 *
 * setup(state_type, track_type, limits_type) is called once by plausible.py; it finds the slot offsets
 * of the fields read and written (member descriptors of object type) and refuses types it cannot read.
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <structmember.h>
#include <math.h>

static PyTypeObject *state_type = NULL;
static PyTypeObject *track_type = NULL;
static PyTypeObject *limits_type = NULL;

/* slot offsets, in bytes */
static Py_ssize_t o_uav_id, o_mission_id, o_mode, o_seq, o_stamp_ns, o_t_s, o_x_m, o_y_m, o_heading_rad;
static Py_ssize_t o_accepted, o_accepted_s, o_candidate, o_lead_max, o_lead_scale;

static PyObject *s_bounds = NULL; /* interned "bounds" */

#define SLOT(obj, off) (*(PyObject **)((char *)(obj) + (off)))

static int offset_of(PyTypeObject *type, const char *name, Py_ssize_t *out)
{
    PyObject *descr = PyObject_GetAttrString((PyObject *)type, name);
    if (descr == NULL)
        return -1;
    if (!PyObject_TypeCheck(descr, &PyMemberDescr_Type)) {
        PyErr_Format(PyExc_TypeError, "%s.%s is not a slot", type->tp_name, name);
        Py_DECREF(descr);
        return -1;
    }
    PyMemberDef *m = ((PyMemberDescrObject *)descr)->d_member;
    if (m->type != T_OBJECT_EX && m->type != T_OBJECT) {
        PyErr_Format(PyExc_TypeError, "%s.%s is not an object slot", type->tp_name, name);
        Py_DECREF(descr);
        return -1;
    }
    *out = m->offset;
    Py_DECREF(descr);
    return 0;
}

static PyObject *setup(PyObject *self, PyObject *args)
{
    PyTypeObject *st, *tt, *lt;
    if (!PyArg_ParseTuple(args, "O!O!O!", &PyType_Type, &st, &PyType_Type, &tt, &PyType_Type, &lt))
        return NULL;
    Py_ssize_t o_bounds;
    if (offset_of(lt, "bounds", &o_bounds))
        return NULL;
    if (offset_of(st, "uav_id", &o_uav_id) || offset_of(st, "mission_id", &o_mission_id) ||
        offset_of(st, "mode", &o_mode) || offset_of(st, "seq", &o_seq) || offset_of(st, "stamp_ns", &o_stamp_ns) ||
        offset_of(st, "t_s", &o_t_s) || offset_of(st, "x_m", &o_x_m) || offset_of(st, "y_m", &o_y_m) ||
        offset_of(st, "heading_rad", &o_heading_rad) || offset_of(tt, "accepted", &o_accepted) ||
        offset_of(tt, "accepted_s", &o_accepted_s) || offset_of(tt, "candidate", &o_candidate) ||
        offset_of(tt, "lead_max", &o_lead_max) || offset_of(tt, "lead_scale", &o_lead_scale))
        return NULL;
    Py_XSETREF(state_type, (PyTypeObject *)Py_NewRef(st));
    Py_XSETREF(track_type, (PyTypeObject *)Py_NewRef(tt));
    Py_XSETREF(limits_type, (PyTypeObject *)Py_NewRef(lt));
    Py_RETURN_NONE;
}

/* a float slot's value; 0 when the slot holds anything else (then the state is handed over) */
static inline int get_double(PyObject *obj, Py_ssize_t off, double *out)
{
    PyObject *v = SLOT(obj, off);
    if (v == NULL || !PyFloat_CheckExact(v))
        return 0;
    *out = PyFloat_AS_DOUBLE(v);
    return 1;
}

/* an int slot's value in int64; 0 when it holds anything else or a value out of range */
static inline int get_i64(PyObject *obj, Py_ssize_t off, long long *out)
{
    PyObject *v = SLOT(obj, off);
    if (v == NULL || !PyLong_CheckExact(v))
        return 0;
    int overflow = 0;
    long long x = PyLong_AsLongLongAndOverflow(v, &overflow);
    if (overflow || (x == -1 && PyErr_Occurred())) {
        PyErr_Clear();
        return 0;
    }
    *out = x;
    return 1;
}

/* Python's ``==`` on two slot values that are exact str or None (1 equal, 0 not); 0 for anything else,
 * which hands the state over: no Python code may run here (a str subclass's __eq__ could) */
static inline int same(PyObject *a, PyObject *b)
{
    if (a == b)
        return a != NULL;
    if (a == NULL || b == NULL || !PyUnicode_CheckExact(a) || !PyUnicode_CheckExact(b))
        return 0;
    return PyUnicode_Compare(a, b) == 0;
}

/* Python's float ``x % y`` (Objects/floatobject.c float_rem) */
static inline double py_fmod(double vx, double wx)
{
    double mod = fmod(vx, wx);
    if (mod) {
        if ((wx < 0) != (mod < 0))
            mod += wx;
    } else {
        mod = copysign(0.0, wx);
    }
    return mod;
}

typedef struct {
    PyObject *limits;
    double stamp_jump_s, scale, time_jump_s, reach_mps, slack_m, turn_radps, turn_slack_rad;
} Bounds;

/* the bounds tuple of a limits object (plausible._Bounds); 0 when it cannot be read as doubles, or the
 * object is not exactly the limits type (its attribute lookup could run Python code) */
static int read_bounds(PyObject *limits, Bounds *b)
{
    if (Py_TYPE(limits) != limits_type)
        return 0;
    PyObject *t = PyObject_GetAttr(limits, s_bounds);
    if (t == NULL) {
        PyErr_Clear();
        return 0;
    }
    int ok = PyTuple_CheckExact(t) && PyTuple_GET_SIZE(t) == 8;
    double v[7];
    for (Py_ssize_t i = 1; ok && i < 8; i++) {
        PyObject *x = PyTuple_GET_ITEM(t, i);
        if (PyFloat_CheckExact(x))
            v[i - 1] = PyFloat_AS_DOUBLE(x);
        else
            ok = 0;
    }
    Py_DECREF(t);
    if (!ok)
        return 0;
    b->limits = limits;
    b->stamp_jump_s = v[0];
    b->scale = v[1];
    b->time_jump_s = v[2];
    b->reach_mps = v[3];
    b->slack_m = v[4];
    b->turn_radps = v[5];
    b->turn_slack_rad = v[6];
    return 1;
}

/* set a track's object slot to ``v`` (a new reference is taken) */
static inline void set_slot(PyObject *obj, Py_ssize_t off, PyObject *v)
{
    PyObject *old = SLOT(obj, off);
    Py_INCREF(v);
    SLOT(obj, off) = v;
    Py_XDECREF(old);
}

/* Take states[i] if it is the usual case and plausible: 1 taken, 0 handed over, -1 error. */
static int take(PyObject *n, double received_s, PyObject *recv_obj, PyObject *tracks, PyObject *limits,
                PyObject *deflt, Bounds *cache)
{
    if (Py_TYPE(n) != state_type)
        return 0;
    PyObject *mission = SLOT(n, o_mission_id), *uav = SLOT(n, o_uav_id);
    if (mission == NULL || uav == NULL)
        return 0;
    PyObject *tr = PyDict_GetItemWithError(tracks, uav); /* borrowed */
    if (tr == NULL)
        return PyErr_Occurred() ? -1 : 0;
    if (Py_TYPE(tr) != track_type || SLOT(tr, o_candidate) != Py_None)
        return 0;
    PyObject *p = SLOT(tr, o_accepted);
    if (p == NULL || Py_TYPE(p) != state_type)
        return 0;
    long long seq, p_seq, stamp, p_stamp;
    if (!get_i64(n, o_seq, &seq) || !get_i64(p, o_seq, &p_seq) || !(seq > p_seq))
        return 0;
    if (!same(mission, SLOT(p, o_mission_id)) || !same(SLOT(n, o_mode), SLOT(p, o_mode)))
        return 0;
    PyObject *lim = PyDict_GetItemWithError(limits, mission);
    if (lim == NULL) {
        if (PyErr_Occurred())
            return -1;
        lim = deflt;
    }
    if (cache->limits != lim && !read_bounds(lim, cache))
        return 0;
    const Bounds *b = cache;
    double accepted_s, n_t, p_t, lead_max, lead_scale, nx, px, ny, py, nh, ph;
    if (!get_i64(n, o_stamp_ns, &stamp) || !get_i64(p, o_stamp_ns, &p_stamp) || !get_double(tr, o_accepted_s, &accepted_s) ||
        !get_double(n, o_t_s, &n_t) || !get_double(p, o_t_s, &p_t) || !get_double(tr, o_lead_max, &lead_max) ||
        !get_double(tr, o_lead_scale, &lead_scale))
        return 0;
    long long d_stamp_ns;
    if (__builtin_sub_overflow(stamp, p_stamp, &d_stamp_ns))
        return 0;
    double d_recv = received_s - accepted_s;
    double d_stamp = (double)d_stamp_ns * 1e-9;
    double dt = n_t - p_t;
    double lead = n_t - b->scale * ((double)stamp * 1e-9);
    int same_scale = lead_scale == b->scale;
    if (!(-b->stamp_jump_s <= d_stamp && d_stamp <= (d_recv > 0.0 ? d_recv : 0.0) + b->stamp_jump_s &&
          dt >= -b->time_jump_s &&
          (dt <= b->scale * (d_stamp > 0.0 ? d_stamp : 0.0) + b->time_jump_s ||
           lead <= (same_scale ? lead_max : -INFINITY) + b->time_jump_s)))
        return 0;
    if (!get_double(n, o_x_m, &nx) || !get_double(p, o_x_m, &px) || !get_double(n, o_y_m, &ny) ||
        !get_double(p, o_y_m, &py) || !get_double(n, o_heading_rad, &nh) || !get_double(p, o_heading_rad, &ph))
        return 0;
    double dt_abs = dt >= 0.0 ? dt : -dt;
    double dx = nx - px, dy = ny - py;
    double reach_m = b->reach_mps * dt_abs + b->slack_m;
    double allowed = b->turn_radps * dt_abs + b->turn_slack_rad;
    if (!(dx * dx + dy * dy <= reach_m * reach_m))
        return 0;
    if (allowed < M_PI && fabs(py_fmod(nh - ph + M_PI, 2.0 * M_PI) - M_PI) > allowed)
        return 0;
    /* taken: the track follows it (plausible._Track.follow on the same clock) */
    if (!same_scale || lead > lead_max) {
        PyObject *lead_obj = PyFloat_FromDouble(lead);
        if (lead_obj == NULL)
            return -1;
        set_slot(tr, o_lead_max, lead_obj);
        Py_DECREF(lead_obj);
        if (!same_scale) {
            PyObject *scale_obj = PyFloat_FromDouble(b->scale);
            if (scale_obj == NULL)
                return -1;
            set_slot(tr, o_lead_scale, scale_obj);
            Py_DECREF(scale_obj);
        }
    }
    set_slot(tr, o_accepted, n);
    set_slot(tr, o_accepted_s, recv_obj);
    return 1;
}

static PyObject *usual(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    if (nargs != 6) {
        PyErr_SetString(PyExc_TypeError, "usual(states, start, received_s, tracks, limits, default)");
        return NULL;
    }
    PyObject *states = args[0], *tracks = args[3], *limits = args[4], *deflt = args[5];
    if (state_type == NULL || track_type == NULL) {
        PyErr_SetString(PyExc_RuntimeError, "protocol._judge.setup() was not called");
        return NULL;
    }
    if (!PyList_CheckExact(states) && !PyTuple_CheckExact(states)) {
        PyErr_SetString(PyExc_TypeError, "states must be a list or a tuple");
        return NULL;
    }
    if (!PyDict_CheckExact(tracks) || !PyDict_CheckExact(limits)) {
        PyErr_SetString(PyExc_TypeError, "tracks and limits must be dicts");
        return NULL;
    }
    Py_ssize_t start = PyLong_AsSsize_t(args[1]);
    if (start == -1 && PyErr_Occurred())
        return NULL;
    double received_s = PyFloat_AsDouble(args[2]);
    if (received_s == -1.0 && PyErr_Occurred())
        return NULL;
    PyObject *recv_obj = PyFloat_FromDouble(received_s);
    if (recv_obj == NULL)
        return NULL;
    Bounds cache = {NULL};
    Py_ssize_t size = PySequence_Fast_GET_SIZE(states), i = start < 0 ? 0 : start;
    PyObject **items = PySequence_Fast_ITEMS(states);
    for (; i < size; i++) {
        /* nothing in take() runs Python code, so the list cannot change under us */
        int r = take(items[i], received_s, recv_obj, tracks, limits, deflt, &cache);
        if (r < 0) {
            Py_DECREF(recv_obj);
            return NULL;
        }
        if (r == 0)
            break;
    }
    Py_DECREF(recv_obj);
    return PyLong_FromSsize_t(i);
}

static PyMethodDef methods[] = {
    {"setup", setup, METH_VARARGS, "setup(state_type, track_type, limits_type): find the slots read and written."},
    {"usual", (PyCFunction)(void (*)(void))usual, METH_FASTCALL,
     "usual(states, start, received_s, tracks, limits, default) -> index of the first state not taken."},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module = {
    PyModuleDef_HEAD_INIT, "protocol._judge",
    "The plausibility judge's usual case, compiled (protocol.plausible; issue 15).", -1, methods,
};

PyMODINIT_FUNC PyInit__judge(void)
{
    s_bounds = PyUnicode_InternFromString("bounds");
    if (s_bounds == NULL)
        return NULL;
    return PyModule_Create(&module);
}
