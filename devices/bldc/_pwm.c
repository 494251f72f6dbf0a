/* The BLDC drive's PWM kernel: devices/bldc/pwm.py compiled (CPython C API).
 *
 * Each function mirrors the function of the same name in devices/bldc/pwm.py and does
 * exactly its floating-point operations in the same order (IEEE double, built with
 * -ffp-contract=off -fno-fast-math: no FMA, no reassociation), so a drive stepped by
 * either form gives the same bits (tests/test_bldc_native.py). Python's round() is
 * round-half-to-even: nearbyint() under the default rounding mode, and, like round(), a NaN
 * or an infinity raises. The world's load is a Python callable load(t, x, v), called
 * through vectorcall; its exception propagates. A Python int argument is converted to a
 * double as Python's float arithmetic converts it (PyFloat_AsDouble).
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <math.h>

#define PWM_US 50
#define CODE_MIN (-2048.0)
#define CODE_MAX 2047.0
#define DUTY_STEPS 1000.0
#define BOUND_MARGIN (1.0 + 1e-9) /* pwm.BOUND_MARGIN */

/* round(value) as Python's round() gives it, as a double: half to even; NaN and
 * infinities raise; an int has no sign of zero, so -0.0 becomes 0.0 (+ 0.0 does that
 * under the default rounding mode, and the compiler may not drop it). */
static int
py_round(double value, double *out)
{
    if (isnan(value)) {
        PyErr_SetString(PyExc_ValueError, "cannot convert float NaN to integer");
        return -1;
    }
    if (isinf(value)) {
        PyErr_SetString(PyExc_OverflowError, "cannot convert float infinity to integer");
        return -1;
    }
    *out = nearbyint(value) + 0.0;
    return 0;
}

/* A kernel's load argument (pwm.load_force): None, the world's callable, or a tuple
 * (callable, lo, hi, kx, x0, kv) whose affine law holds for lo <= t < hi. */
typedef struct {
    PyObject *call;
    int piece;
    double lo, hi, kx, x0, kv;
} Load;

static int get_double(PyObject *obj, double *out);

static int
get_load(PyObject *obj, Load *load)
{
    load->call = obj;
    load->piece = 0;
    if (!PyTuple_Check(obj)) {
        return 0;
    }
    if (PyTuple_GET_SIZE(obj) != 6) {
        PyErr_SetString(PyExc_ValueError, "load must be (callable, lo, hi, kx, x0, kv)");
        return -1;
    }
    load->call = PyTuple_GET_ITEM(obj, 0);
    load->piece = 1;
    return (get_double(PyTuple_GET_ITEM(obj, 1), &load->lo) ||
            get_double(PyTuple_GET_ITEM(obj, 2), &load->hi) ||
            get_double(PyTuple_GET_ITEM(obj, 3), &load->kx) ||
            get_double(PyTuple_GET_ITEM(obj, 4), &load->x0) ||
            get_double(PyTuple_GET_ITEM(obj, 5), &load->kv))
               ? -1
               : 0;
}

/* The world's force at t_us as pwm.py's period kernels have it: the affine law inside
 * its interval, else ``load(t_us * 1e-6, x, v) if load else 0.0``; -1 on its exception. */
static int
call_load(const Load *load, long long t_us, double x, double v, double *force)
{
    double t_s = (double)t_us * 1e-6;
    if (load->piece && load->lo <= t_s && t_s < load->hi) {
        *force = 0.0 + (load->kx * (x - load->x0) - load->kv * v);
        return 0;
    }
    if (load->call == Py_None) {
        *force = 0.0;
        return 0;
    }
    PyObject *args[3] = {PyFloat_FromDouble(t_s), PyFloat_FromDouble(x), PyFloat_FromDouble(v)};
    PyObject *result = NULL;
    if (args[0] && args[1] && args[2]) {
        result = PyObject_Vectorcall(load->call, args, 3, NULL);
    }
    Py_XDECREF(args[0]);
    Py_XDECREF(args[1]);
    Py_XDECREF(args[2]);
    if (result == NULL) {
        return -1;
    }
    *force = PyFloat_AsDouble(result);
    Py_DECREF(result);
    return (*force == -1.0 && PyErr_Occurred()) ? -1 : 0;
}

static int
get_doubles(PyObject *seq, double *out, Py_ssize_t n, const char *what)
{
    if (!PyTuple_Check(seq) || PyTuple_GET_SIZE(seq) != n) {
        PyErr_Format(PyExc_TypeError, "%s must be a tuple of %zd floats", what, n);
        return -1;
    }
    for (Py_ssize_t k = 0; k < n; k++) {
        out[k] = PyFloat_AsDouble(PyTuple_GET_ITEM(seq, k));
        if (out[k] == -1.0 && PyErr_Occurred()) {
            return -1;
        }
    }
    return 0;
}

static int
get_double(PyObject *obj, double *out)
{
    *out = PyFloat_AsDouble(obj);
    return (*out == -1.0 && PyErr_Occurred()) ? -1 : 0;
}

static int
get_args(PyObject *const *args, Py_ssize_t nargs, Py_ssize_t want, const char *name)
{
    if (nargs != want) {
        PyErr_Format(PyExc_TypeError, "%s() takes %zd arguments (%zd given)", name, want, nargs);
        return -1;
    }
    return 0;
}

/* One ZOH step of [i, x, v] with the period's mean voltage u and force f, with the end
 * stops (LinearMotorAxis.advance, written as pwm.py writes it): at rest on a stop and
 * pushed into it, the blocked mover's step (b: K_F, stiffness, decay, gain); a stop
 * crossed puts the mover on it at rest. */
static void
motor_step(const double *k, const double *b, double low_m, double high_m, double u, double f,
           double *i, double *x, double *v)
{
    double i0 = *i, x0 = *x, v0 = *v;
    if (v0 == 0.0 && (x0 == low_m || x0 == high_m)) {
        double push = b[0] * i0 - b[1] * x0 + f;
        if (x0 == low_m ? push <= 0.0 : push >= 0.0) {
            *i = b[2] * i0 + b[3] * u;
            return;
        }
    }
    *i = k[0] * i0 + k[1] * x0 + k[2] * v0 + k[3] * u + k[4] * f;
    *x = k[5] * i0 + k[6] * x0 + k[7] * v0 + k[8] * u + k[9] * f;
    *v = k[10] * i0 + k[11] * x0 + k[12] * v0 + k[13] * u + k[14] * f;
    if (*x < low_m) {
        *x = low_m;
        *v = 0.0;
    }
    else if (*x > high_m) {
        *x = high_m;
        *v = 0.0;
    }
}

/* pwm.voltage_periods(t, stop, checked, periods, i, x, v, a, u, c, safe_a, decay,
 * mean_factor, coeffs, low_m, high_m, blocked, load) -> (t, i, x, v, a, u, broke) */
static PyObject *
voltage_periods(PyObject *module, PyObject *const *args, Py_ssize_t nargs)
{
    double i, x, v, a, u, c, safe_a, decay, mean_factor, low_m, high_m, k[15], b[4], force;
    if (get_args(args, nargs, 18, "voltage_periods") < 0) {
        return NULL;
    }
    long long t = PyLong_AsLongLong(args[0]);
    long long stop = PyLong_AsLongLong(args[1]);
    int checked = PyObject_IsTrue(args[2]);
    long long periods = PyLong_AsLongLong(args[3]);
    if (checked < 0 || PyErr_Occurred() || get_double(args[4], &i) || get_double(args[5], &x) ||
        get_double(args[6], &v) || get_double(args[7], &a) || get_double(args[8], &u) ||
        get_double(args[9], &c) || get_double(args[10], &safe_a) ||
        get_double(args[11], &decay) || get_double(args[12], &mean_factor) ||
        get_doubles(args[13], k, 15, "coeffs") || get_double(args[14], &low_m) ||
        get_double(args[15], &high_m) || get_doubles(args[16], b, 4, "blocked")) {
        return NULL;
    }
    Load load;
    if (get_load(args[17], &load) < 0) {
        return NULL;
    }
    int broke = 0;
    while (t < stop && periods != 0) {
        if (!checked && !(-safe_a < i && i < safe_a)) {
            broke = 1;
            break;
        }
        checked = 0;
        if (call_load(&load, t, x, v, &force) < 0) {
            return NULL;
        }
        double gap = a - c;
        a = c + gap * decay;
        u = c + gap * mean_factor;
        motor_step(k, b, low_m, high_m, u, force, &i, &x, &v);
        t += PWM_US;
        periods--;
    }
    return Py_BuildValue("(LdddddN)", t, i, x, v, a, u, PyBool_FromLong(broke));
}

/* pwm.current_periods(t, stop, periods, i, x, v, a, u, c, integral, sample, reference,
 * sensor, trip_a, kp, ki, limit, pwm_s, decay, mean_factor, coeffs, low_m, high_m, blocked,
 * load)
 * -> (t, i, x, v, a, u, c, integral, sample, broke) */
static PyObject *
current_periods(PyObject *module, PyObject *const *args, Py_ssize_t nargs)
{
    double i, x, v, a, u, c, integral, sample, reference, sensor, trip_a, kp, ki, limit;
    double pwm_s, decay, mean_factor, low_m, high_m, k[15], b[4], force, code, duty;
    const double lsb_v = 2 * 10.0 / 4096; /* electronics.LSB_V */
    if (get_args(args, nargs, 25, "current_periods") < 0) {
        return NULL;
    }
    long long t = PyLong_AsLongLong(args[0]);
    long long stop = PyLong_AsLongLong(args[1]);
    long long periods = PyLong_AsLongLong(args[2]);
    if (PyErr_Occurred() || get_double(args[3], &i) || get_double(args[4], &x) ||
        get_double(args[5], &v) || get_double(args[6], &a) || get_double(args[7], &u) ||
        get_double(args[8], &c) || get_double(args[9], &integral) ||
        get_double(args[10], &sample) || get_double(args[11], &reference) ||
        get_double(args[12], &sensor) || get_double(args[13], &trip_a) ||
        get_double(args[14], &kp) || get_double(args[15], &ki) || get_double(args[16], &limit) ||
        get_double(args[17], &pwm_s) || get_double(args[18], &decay) ||
        get_double(args[19], &mean_factor) || get_doubles(args[20], k, 15, "coeffs") ||
        get_double(args[21], &low_m) || get_double(args[22], &high_m) ||
        get_doubles(args[23], b, 4, "blocked")) {
        return NULL;
    }
    Load load;
    if (get_load(args[24], &load) < 0) {
        return NULL;
    }
    int broke = 0;
    while (t < stop && periods != 0) {
        if (py_round(i * sensor / lsb_v, &code) < 0) {
            return NULL;
        }
        code = code < CODE_MIN ? CODE_MIN : code > CODE_MAX ? CODE_MAX : code;
        double sample_a = code * lsb_v / sensor;
        if (fabs(sample_a) > trip_a) {
            broke = 1;
            break;
        }
        double error = reference - sample;
        sample = sample_a;
        double command = kp * error + integral;
        if (-limit < command && command < limit) {
            integral = integral + ki * error * pwm_s;
        }
        else {
            if (command * error < 0) {
                integral = integral + ki * error * pwm_s;
            }
            command = command < -limit ? -limit : (command > limit ? limit : command);
        }
        if (py_round(command / limit * DUTY_STEPS, &duty) < 0) {
            return NULL;
        }
        c = duty * limit / DUTY_STEPS;
        if (call_load(&load, t, x, v, &force) < 0) {
            return NULL;
        }
        double gap = a - c;
        a = c + gap * decay;
        u = c + gap * mean_factor;
        motor_step(k, b, low_m, high_m, u, force, &i, &x, &v);
        t += PWM_US;
        periods--;
    }
    return Py_BuildValue("(LddddddddN)", t, i, x, v, a, u, c, integral, sample,
                         PyBool_FromLong(broke));
}

/* pwm.held_bound(w, bounds, slack, final, r_ohm, k_e, trip, dc_link_v)
 * -> (state, over_trip, over_dc_link) */
static PyObject *
held_bound(PyObject *module, PyObject *const *args, Py_ssize_t nargs)
{
    double w[8], m[8], d[8], slack[2], row[8], r_ohm, k_e, trip, dc_link_v;
    int over[2] = {0, 0};
    if (get_args(args, nargs, 8, "held_bound") < 0) {
        return NULL;
    }
    if (!PyTuple_Check(args[0]) || !PyTuple_Check(args[1]) || !PyList_Check(args[3])) {
        PyErr_SetString(PyExc_TypeError, "held_bound(tuple, tuple, tuple, list, ...)");
        return NULL;
    }
    Py_ssize_t n = PyTuple_GET_SIZE(args[0]);
    if ((n != 6 && n != 8) || get_doubles(args[0], w, n, "w") ||
        get_doubles(args[2], slack, 2, "slack") || get_double(args[4], &r_ohm) ||
        get_double(args[5], &k_e) || get_double(args[6], &trip) ||
        get_double(args[7], &dc_link_v)) {
        return NULL;
    }
    int voltage = n == 6;
    double base = r_ohm * w[0] + k_e * w[2];
    double size = 0.0;
    d[0] = fabs(w[0]);
    d[1] = fabs(w[1]);
    d[2] = fabs(w[2]);
    d[3] = fabs(w[3] - base);
    d[4] = fabs(w[4] - base);
    if (voltage) {
        d[5] = fabs(w[5]);
    }
    else {
        d[5] = fabs(w[5] - w[0]);
        d[6] = fabs(w[6] - w[0]);
        d[7] = fabs(w[7]);
    }
    size = fabs(w[0]) + fabs(w[1]);
    for (Py_ssize_t col = 2; col < n; col++) {
        size = size + fabs(w[col]);
    }
    for (int group = 0; group < (voltage ? 1 : 2); group++) {
        double level = group == 0 ? trip : dc_link_v;
        if (PyTuple_GET_SIZE(args[1]) <= group ||
            get_doubles(PyTuple_GET_ITEM(args[1], group), m, n, "bounds") < 0) {
            return NULL;
        }
        double bound = m[0] * d[0] + m[1] * d[1];
        for (Py_ssize_t col = 2; col < n; col++) {
            bound = bound + m[col] * d[col];
        }
        over[group] = !(bound * BOUND_MARGIN + slack[group] * size < level);
    }
    Py_ssize_t rows = PyList_GET_SIZE(args[3]);
    PyObject *state = PyTuple_New(rows);
    if (state == NULL) {
        return NULL;
    }
    for (Py_ssize_t r = 0; r < rows; r++) {
        if (get_doubles(PyList_GET_ITEM(args[3], r), row, n, "final row") < 0) {
            Py_DECREF(state);
            return NULL;
        }
        double value = row[0] * w[0] + row[1] * w[1];
        for (Py_ssize_t col = 2; col < n; col++) {
            value = value + row[col] * w[col];
        }
        PyObject *item = PyFloat_FromDouble(value);
        if (item == NULL) {
            Py_DECREF(state);
            return NULL;
        }
        PyTuple_SET_ITEM(state, r, item);
    }
    return Py_BuildValue("(NNN)", state, PyBool_FromLong(over[0]), PyBool_FromLong(over[1]));
}

static PyMethodDef methods[] = {
    {"voltage_periods", (PyCFunction)(void (*)(void))voltage_periods, METH_FASTCALL,
     "Whole PWM periods with the duty held (pwm.voltage_periods)."},
    {"current_periods", (PyCFunction)(void (*)(void))current_periods, METH_FASTCALL,
     "Whole PWM periods under the current PI (pwm.current_periods)."},
    {"held_bound", (PyCFunction)(void (*)(void))held_bound, METH_FASTCALL,
     "A held stretch's check bounds and end state (pwm.held_bound)."},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module = {
    PyModuleDef_HEAD_INIT, "devices.bldc._pwm",
    "The BLDC drive's PWM kernel, compiled: the functions of devices/bldc/pwm.py.", -1,
    methods,
};

PyMODINIT_FUNC
PyInit__pwm(void)
{
    return PyModule_Create(&module);
}
