/* The fixed-format fast path of contactprep.io.kitml.read_fke: KIT-ML _fke.csv rows of
 * plain decimal numbers into float32, at several times pyarrow's speed.
 *
 * parse_into(data, out, ncols) -> rows parsed, or -1 for anything but the plain format
 * (then the caller's general parsers read the file and word its error):
 *   data   bytes-like, the rows after the header line; every row exactly `ncols` fields
 *          separated by ',' and ended by '\n' (the last row may end the data instead);
 *   out    writable C-contiguous float32 buffer of rows * (ncols - 1) values or more (more
 *          rows than that: -1); it receives every field but
 *          the first (the frame index, which is checked to be a number and dropped);
 *   fields match -?[0-9]+(\.[0-9]+)?([eE][-+]?[0-9]+)? and nothing else.
 *
 * Rounding is the same as the float64 parse and float32 cast of the other paths: a value
 * whose decimal mantissa is below 2^53 and whose decimal exponent is within +-22 is one
 * exact integer times or over one exact power of ten (a single correctly rounded IEEE
 * operation, Clinger's fast path); any other goes through strtod, which is correctly rounded
 * in the C libraries we build on. Values that are not finite or exceed float32's range give
 * -1, so the caller's message names them.
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <float.h>
#include <math.h>
#include <stdint.h>
#include <stdlib.h>
#include <string.h>

static const double POW10[23] = {
    1e0, 1e1, 1e2, 1e3, 1e4, 1e5, 1e6, 1e7, 1e8, 1e9, 1e10, 1e11,
    1e12, 1e13, 1e14, 1e15, 1e16, 1e17, 1e18, 1e19, 1e20, 1e21, 1e22};

/* One field at p (end: end of data). Sets *value and returns the pointer just past the
 * field, or NULL when the field is not in the plain format. */
static const char *parse_number(const char *p, const char *end, double *value)
{
    const char *start = p;
    int negative = 0;
    uint64_t mantissa = 0;
    int digits = 0;     /* significant digits held in mantissa */
    int dropped = 0;    /* significant digits beyond 19: strtod decides */
    int exp10 = 0;

    if (p < end && *p == '-') {
        negative = 1;
        p++;
    }
    if (p >= end || *p < '0' || *p > '9')
        return NULL;
    for (; p < end && *p >= '0' && *p <= '9'; p++) {
        if (digits == 0 && *p == '0')
            continue;   /* leading zero */
        if (digits < 19) {
            mantissa = mantissa * 10 + (uint64_t)(*p - '0');
            digits++;
        } else {
            dropped++;
            exp10++;
        }
    }
    if (p < end && *p == '.') {
        p++;
        if (p >= end || *p < '0' || *p > '9')
            return NULL;
        for (; p < end && *p >= '0' && *p <= '9'; p++) {
            if (digits == 0 && *p == '0') {
                exp10--;
                continue;
            }
            if (digits < 19) {
                mantissa = mantissa * 10 + (uint64_t)(*p - '0');
                digits++;
                exp10--;
            } else {
                dropped++;
            }
        }
    }
    if (p < end && (*p == 'e' || *p == 'E')) {
        int eneg = 0, e = 0;
        p++;
        if (p < end && (*p == '+' || *p == '-')) {
            eneg = *p == '-';
            p++;
        }
        if (p >= end || *p < '0' || *p > '9')
            return NULL;
        for (; p < end && *p >= '0' && *p <= '9'; p++)
            if (e < 100000)
                e = e * 10 + (*p - '0');
        exp10 += eneg ? -e : e;
    }
    if (mantissa == 0 && !dropped) {
        *value = negative ? -0.0 : 0.0;
    } else if (!dropped && mantissa <= ((uint64_t)1 << 53) && exp10 >= -22 && exp10 <= 22) {
        double m = (double)mantissa;
        double v = exp10 < 0 ? m / POW10[-exp10] : m * POW10[exp10];
        *value = negative ? -v : v;
    } else {
        char buf[128];
        size_t n = (size_t)(p - start);
        if (n >= sizeof buf)
            return NULL;
        memcpy(buf, start, n);
        buf[n] = '\0';
        *value = strtod(buf, NULL);
    }
    return p;
}

/* parse_number for a field followed, somewhere before the end of the data, by a '\n'
 * (every row but an unterminated last one): no bounds checks, since each scan stops at a
 * character it cannot take and the '\n' is one. The plain case, up to 19 digits and no
 * exponent, is one integer over one power of ten, as in parse_number (the same value: its
 * leading zeros add nothing to the integer); anything else goes to parse_number. (Reading
 * 8 digits at a time with word arithmetic was tried: slower on these files, ~9-digit numbers
 * whose decimal point moves.) */
static const char *parse_terminated(const char *p, const char *end, double *value)
{
    const char *start = p;
    int negative = *p == '-';
    uint64_t mantissa = 0;
    int frac = 0;
    p += negative;
    const char *digits = p;
    while ((unsigned)(*p - '0') < 10u)
        mantissa = mantissa * 10 + (uint64_t)(*p++ - '0');
    if (p == digits)
        return NULL;
    if (*p == '.') {
        const char *f = ++p;
        while ((unsigned)(*p - '0') < 10u)
            mantissa = mantissa * 10 + (uint64_t)(*p++ - '0');
        frac = (int)(p - f);
        if (frac == 0)
            return NULL;
    }
    if (*p == 'e' || *p == 'E' || p - digits - (frac > 0) > 19 || frac > 22 ||
        mantissa > ((uint64_t)1 << 53))
        return parse_number(start, end, value);
    double v = (double)mantissa / POW10[frac];
    *value = negative ? -v : v;
    return p;
}

/* Field c's value into the output (all fields but the first, the frame index): 0, or -1 for
 * a value that is not finite or beyond float32's range. */
static inline int keep(double v, Py_ssize_t c, float *dst, Py_ssize_t *written)
{
    if (c == 0)
        return 0;
    if (!isfinite(v) || fabs(v) > FLT_MAX)
        return -1;
    dst[(*written)++] = (float)v;
    return 0;
}

static PyObject *parse_into(PyObject *self, PyObject *args)
{
    Py_buffer data, out;
    Py_ssize_t ncols;
    if (!PyArg_ParseTuple(args, "y*w*n", &data, &out, &ncols))
        return NULL;
    Py_ssize_t rows = -1;
    if (ncols < 2 || out.len % (Py_ssize_t)sizeof(float)) {
        PyBuffer_Release(&data);
        PyBuffer_Release(&out);
        PyErr_SetString(PyExc_ValueError, "parse_into needs ncols >= 2 and a float32 buffer");
        return NULL;
    }
    const char *p = (const char *)data.buf, *end = p + data.len;
    float *dst = (float *)out.buf;
    Py_ssize_t room = out.len / (Py_ssize_t)sizeof(float);
    Py_ssize_t n = 0, written = 0;

    Py_BEGIN_ALLOW_THREADS
    /* The rows up to the last '\n' need no bounds checks (parse_terminated). */
    const char *last_nl = end - 1;
    while (last_nl >= p && *last_nl != '\n')
        last_nl--;
    while (p <= last_nl) {
        if (written + ncols - 1 > room)
            goto bad;
        for (Py_ssize_t c = 0; c < ncols; c++) {
            double v;
            p = parse_terminated(p, end, &v);
            if (p == NULL || keep(v, c, dst, &written))
                goto bad;
            if (*p != (c < ncols - 1 ? ',' : '\n'))
                goto bad;
            p++;
        }
        n++;
    }
    while (p < end) {
        if (written + ncols - 1 > room)
            goto bad;
        for (Py_ssize_t c = 0; c < ncols; c++) {
            double v;
            p = parse_number(p, end, &v);
            if (p == NULL || keep(v, c, dst, &written))
                goto bad;
            if (c < ncols - 1) {
                if (p >= end || *p != ',')
                    goto bad;
                p++;
            }
        }
        if (p < end) {
            if (*p != '\n')
                goto bad;
            p++;
        }
        n++;
    }
    rows = n;
bad:
    Py_END_ALLOW_THREADS
    PyBuffer_Release(&data);
    PyBuffer_Release(&out);
    return PyLong_FromSsize_t(rows);
}

static PyMethodDef methods[] = {
    {"parse_into", parse_into, METH_VARARGS,
     "parse_into(data, out, ncols) -> rows, or -1 if data is not plain ncols-field decimal rows"},
    {NULL, NULL, 0, NULL}};

static struct PyModuleDef module = {PyModuleDef_HEAD_INIT, "_fke", NULL, -1, methods};

PyMODINIT_FUNC PyInit__fke(void) { return PyModule_Create(&module); }
