/* The two-link arm's RK4 sub-steps: TwoLinkArm.advance's loop (devices/plants/two_link_arm.py)
 * compiled (CPython C API).
 *
 * rk4_steps does exactly the loop's floating-point operations in the same order (IEEE double,
 * built with -ffp-contract=off -fno-fast-math: no FMA, no reassociation), and its cos/sin are
 * the C library's, which Python's math.cos/math.sin call, so an arm stepped by either form
 * has the same bits (tests/test_two_link_arm_native.py compares them); where Python raises
 * (math.cos of an infinity, a division by zero) the kernel raises the same error. Arguments
 * are converted as Python's float arithmetic converts them (PyFloat_AsDouble).
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <math.h>

#define N_ARGS 15

/* out = f(x) as math.cos/math.sin give it: an infinite argument raises ValueError("math
 * domain error") (a NaN gives NaN); the stages' order of the calls does not matter. */
#define TRIG(out, f, x)                                                                       \
    do {                                                                                      \
        double arg_ = (x);                                                                    \
        if (isinf(arg_)) {                                                                    \
            PyErr_SetString(PyExc_ValueError, "math domain error");                           \
            return NULL;                                                                      \
        }                                                                                     \
        (out) = f(arg_);                                                                      \
    } while (0)

/* Python's float division by zero raises; the stages divide by det */
#define CHECK_DIVISOR(x)                                                                      \
    do {                                                                                      \
        if ((x) == 0.0) {                                                                     \
            PyErr_SetString(PyExc_ZeroDivisionError, "float division by zero");               \
            return NULL;                                                                      \
        }                                                                                     \
    } while (0)

/* rk4_steps(a, b, c2, g1, g2, f1, f2, x1, x2, v1, v2, t1, t2, n, h) -> (x1, x2, v1, v2):
 * n sub-steps of h with the torques (t1, t2) held, the arm's lumped parameters
 * (a, b, c2, g1, g2) and viscous friction (f1, f2). */
static PyObject *
rk4_steps(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    (void)self;
    if (nargs != N_ARGS) {
        PyErr_Format(PyExc_TypeError, "rk4_steps takes %d arguments (%zd given)", N_ARGS, nargs);
        return NULL;
    }
    double d[N_ARGS - 2];
    for (int i = 0; i < N_ARGS - 2; i++) {
        d[i] = PyFloat_AsDouble(args[i]);
        if (d[i] == -1.0 && PyErr_Occurred()) {
            return NULL;
        }
    }
    long n = PyLong_AsLong(args[13]);
    if (n == -1 && PyErr_Occurred()) {
        return NULL;
    }
    double h = PyFloat_AsDouble(args[14]);
    if (h == -1.0 && PyErr_Occurred()) {
        return NULL;
    }
    const double a = d[0], b = d[1], c2 = d[2], g1 = d[3], g2 = d[4], f1 = d[5], f2 = d[6];
    double x1 = d[7], x2 = d[8], v1 = d[9], v2 = d[10];
    const double t1 = d[11], t2 = d[12];
    const double half = 0.5 * h;
    const double sixth = h / 6.0;
    const double ac2 = a + c2;
    for (long k = 0; k < n; k++) {
        double bc, hs, m11, m12, c12, r1, r2, det, y1, y2, cy1, cy2, sy2, cy12;
        double a1, a2, b1, b2, e1, e2, d1, d2, kv1, kv2, lv1, lv2, mv1, mv2;
        TRIG(cy2, cos, x2);
        TRIG(sy2, sin, x2);
        TRIG(cy12, cos, x1 + x2);
        TRIG(cy1, cos, x1);
        bc = b * cy2;
        hs = b * sy2;
        m11 = ac2 + 2.0 * bc;
        m12 = c2 + bc;
        c12 = g2 * cy12;
        r1 = t1 - f1 * v1 + hs * (2.0 * v1 + v2) * v2 - (g1 * cy1 + c12);
        r2 = t2 - f2 * v2 - hs * v1 * v1 - c12;
        det = m11 * c2 - m12 * m12;
        CHECK_DIVISOR(det);
        a1 = (c2 * r1 - m12 * r2) / det;
        a2 = (m11 * r2 - m12 * r1) / det;
        kv1 = v1 + half * a1;
        kv2 = v2 + half * a2;
        y1 = x1 + half * v1;
        y2 = x2 + half * v2;
        TRIG(cy2, cos, y2);
        TRIG(sy2, sin, y2);
        TRIG(cy12, cos, y1 + y2);
        TRIG(cy1, cos, y1);
        bc = b * cy2;
        hs = b * sy2;
        m11 = ac2 + 2.0 * bc;
        m12 = c2 + bc;
        c12 = g2 * cy12;
        r1 = t1 - f1 * kv1 + hs * (2.0 * kv1 + kv2) * kv2 - (g1 * cy1 + c12);
        r2 = t2 - f2 * kv2 - hs * kv1 * kv1 - c12;
        det = m11 * c2 - m12 * m12;
        CHECK_DIVISOR(det);
        b1 = (c2 * r1 - m12 * r2) / det;
        b2 = (m11 * r2 - m12 * r1) / det;
        lv1 = v1 + half * b1;
        lv2 = v2 + half * b2;
        y1 = x1 + half * kv1;
        y2 = x2 + half * kv2;
        TRIG(cy2, cos, y2);
        TRIG(sy2, sin, y2);
        TRIG(cy12, cos, y1 + y2);
        TRIG(cy1, cos, y1);
        bc = b * cy2;
        hs = b * sy2;
        m11 = ac2 + 2.0 * bc;
        m12 = c2 + bc;
        c12 = g2 * cy12;
        r1 = t1 - f1 * lv1 + hs * (2.0 * lv1 + lv2) * lv2 - (g1 * cy1 + c12);
        r2 = t2 - f2 * lv2 - hs * lv1 * lv1 - c12;
        det = m11 * c2 - m12 * m12;
        CHECK_DIVISOR(det);
        e1 = (c2 * r1 - m12 * r2) / det;
        e2 = (m11 * r2 - m12 * r1) / det;
        mv1 = v1 + h * e1;
        mv2 = v2 + h * e2;
        y1 = x1 + h * lv1;
        y2 = x2 + h * lv2;
        TRIG(cy2, cos, y2);
        TRIG(sy2, sin, y2);
        TRIG(cy12, cos, y1 + y2);
        TRIG(cy1, cos, y1);
        bc = b * cy2;
        hs = b * sy2;
        m11 = ac2 + 2.0 * bc;
        m12 = c2 + bc;
        c12 = g2 * cy12;
        r1 = t1 - f1 * mv1 + hs * (2.0 * mv1 + mv2) * mv2 - (g1 * cy1 + c12);
        r2 = t2 - f2 * mv2 - hs * mv1 * mv1 - c12;
        det = m11 * c2 - m12 * m12;
        CHECK_DIVISOR(det);
        d1 = (c2 * r1 - m12 * r2) / det;
        d2 = (m11 * r2 - m12 * r1) / det;
        x1 = x1 + sixth * (v1 + 2.0 * kv1 + 2.0 * lv1 + mv1);
        x2 = x2 + sixth * (v2 + 2.0 * kv2 + 2.0 * lv2 + mv2);
        v1 = v1 + sixth * (a1 + 2.0 * b1 + 2.0 * e1 + d1);
        v2 = v2 + sixth * (a2 + 2.0 * b2 + 2.0 * e2 + d2);
    }
    return Py_BuildValue("(dddd)", x1, x2, v1, v2);
}

static PyMethodDef methods[] = {
    {"rk4_steps", (PyCFunction)(void (*)(void))rk4_steps, METH_FASTCALL,
     "rk4_steps(a, b, c2, g1, g2, f1, f2, x1, x2, v1, v2, t1, t2, n, h) -> (x1, x2, v1, v2)"},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module = {
    PyModuleDef_HEAD_INIT, "devices.plants._two_link_arm",
    "The two-link arm's RK4 sub-steps compiled (devices/plants/two_link_arm.py's twin).", -1,
    methods,
};

PyMODINIT_FUNC
PyInit__two_link_arm(void)
{
    return PyModule_Create(&module);
}
