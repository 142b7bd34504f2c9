/* The recorder's fast path in C: a matcher for the token grammars of recorder/schemas.py.
 *
 * recorder.schemas describes each fast-path schema once, as a tree of tokens, and compiles it
 * two ways: to the regular expressions (the pure-Python path) and to the small program this
 * module runs. Grammar(program).read(payload) returns (sec, nsec, seq or None) when the payload
 * is in the grammar's language, else None: the same verdict and the same fields as the regular
 * expressions (tests/test_fast_validation.py compares the two on seeded mutations), in about a
 * tenth of the time, because there is no backtracking to book-keep: every construct of these
 * grammars is possessive or deterministic (see the token functions below).
 *
 * The language: the program's tokens in order, with JSON whitespace (space, tab, LF, CR)
 * allowed before every token and at the end.
 *
 * Program (bytes), a sequence of ops:
 *   OP_LITERAL  n, n bytes            the bytes as they are ("{", "\"pose\"", ":", ...)
 *   OP_VALUE    kind, slot            a token of `kind`; slot 1..3 keeps its integer value
 *                                     (1 sec, 2 nsec, 3 seq), 0 nothing
 *   OP_ONE_OF   count, (n, n bytes)*  one of the words (prefix-free: "true" / "false")
 *   OP_OPTIONAL n_lo, n_hi            the ops in the next n = n_lo + 256 n_hi bytes, if they
 *                                     all match; if not, nothing is consumed and their slots
 *                                     stay empty (the `(?:,"seq":...)?` of a pose)
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <string.h>

enum { OP_LITERAL = 1, OP_VALUE = 2, OP_ONE_OF = 3, OP_OPTIONAL = 4 };
enum { K_COUNT = 1, K_SEC = 2, K_NSEC = 3, K_NUMBER = 4, K_UNIT = 5, K_SIGNED_UNIT = 6, K_STRING = 7 };
#define SLOTS 4 /* 0 (none), sec, nsec, seq */

typedef const unsigned char *cursor;

#define IS_DIGIT(c) ((c) >= '0' && (c) <= '9')

static cursor skip_ws(cursor p, cursor end)
{
    while (p < end && (*p == ' ' || *p == '\t' || *p == '\n' || *p == '\r'))
        p++;
    return p;
}

/* (?:0|[1-9]\d{0,more}+): "0" or a digit string without a leading zero, at most 1 + more
 * digits; a digit after that is left for the next token to refuse. */
static cursor integer(cursor p, cursor end, int more, long long *value)
{
    if (p >= end || !IS_DIGIT(*p))
        return NULL;
    long long v = *p++ - '0';
    if (v != 0)
        for (int i = 0; i < more && p < end && IS_DIGIT(*p); i++)
            v = v * 10 + (*p++ - '0');
    *value = v;
    return p;
}

/* \.\d++ as an optional possessive group: taken only when a digit follows the dot. */
static cursor fraction(cursor p, cursor end)
{
    if (p + 1 < end && *p == '.' && IS_DIGIT(p[1])) {
        p += 2;
        while (p < end && IS_DIGIT(*p))
            p++;
    }
    return p;
}

/* -?(?:0|[1-9]\d{0,15}+)(?:\.\d++)?+(?:[eE][+-]?\d\d?)?+ : at most 16 integer digits and a
 * two-digit exponent, so no value overflows to infinity. */
static cursor number(cursor p, cursor end)
{
    long long ignored;
    if (p < end && *p == '-')
        p++;
    p = integer(p, end, 15, &ignored);
    if (p == NULL)
        return NULL;
    p = fraction(p, end);
    if (p < end && (*p == 'e' || *p == 'E')) {
        cursor q = p + 1;
        if (q < end && (*q == '+' || *q == '-'))
            q++;
        if (q < end && IS_DIGIT(*q)) {
            q++;
            if (q < end && IS_DIGIT(*q))
                q++;
            p = q;
        }
    }
    return p;
}

/* (?:0(?:\.\d++)?+|1(?:\.0++)?+) : a number in [0, 1] without an exponent. */
static cursor unit(cursor p, cursor end)
{
    if (p >= end)
        return NULL;
    if (*p == '0')
        return fraction(p + 1, end);
    if (*p != '1')
        return NULL;
    p++;
    if (p + 1 < end && *p == '.' && p[1] == '0') {
        p += 2;
        while (p < end && *p == '0')
            p++;
    }
    return p;
}

/* "[ !#-\[\]-~]*+" : printable ASCII but the quote and the backslash, so no escapes. */
static cursor string(cursor p, cursor end)
{
    if (p >= end || *p != '"')
        return NULL;
    p++;
    while (p < end && *p >= 0x20 && *p <= 0x7e && *p != '"' && *p != '\\')
        p++;
    return (p < end && *p == '"') ? p + 1 : NULL;
}

static cursor value(cursor p, cursor end, int kind, long long *out)
{
    switch (kind) {
    case K_COUNT: return integer(p, end, 17, out);
    case K_SEC: return integer(p, end, 9, out);
    case K_NSEC: return integer(p, end, 8, out);
    case K_NUMBER: return number(p, end);
    case K_UNIT: return unit(p, end);
    case K_SIGNED_UNIT: return unit(p < end && *p == '-' ? p + 1 : p, end);
    case K_STRING: return string(p, end);
    }
    return NULL;
}

/* The size in bytes of the op at program[i], or 0 when it runs past the program's end. */
static Py_ssize_t op_size(const unsigned char *program, Py_ssize_t size, Py_ssize_t i)
{
    if (i >= size)
        return 0;
    Py_ssize_t j = i + 1;
    switch (program[i]) {
    case OP_LITERAL:
        if (j >= size)
            return 0;
        j += 1 + program[j];
        break;
    case OP_VALUE:
        if (j + 1 >= size || program[j] < K_COUNT || program[j] > K_STRING || program[j + 1] >= SLOTS)
            return 0;
        j += 2;
        break;
    case OP_ONE_OF: {
        if (j >= size)
            return 0;
        int count = program[j++];
        for (int w = 0; w < count; w++) {
            if (j >= size)
                return 0;
            j += 1 + program[j];
        }
        break;
    }
    case OP_OPTIONAL:
        j += 2;
        break;
    default:
        return 0;
    }
    return j <= size ? j - i : 0;
}

/* Run ops [i, stop) from p; the cursor after them, or NULL. */
static cursor run(const unsigned char *program, Py_ssize_t i, Py_ssize_t stop, cursor p, cursor end,
                  long long *slots, char *have)
{
    while (i < stop) {
        const unsigned char *op = program + i;
        p = skip_ws(p, end);
        switch (op[0]) {
        case OP_LITERAL: {
            size_t n = op[1];
            if ((size_t)(end - p) < n || memcmp(p, op + 2, n) != 0)
                return NULL;
            p += n;
            i += 2 + n;
            break;
        }
        case OP_VALUE: {
            long long v = 0;
            p = value(p, end, op[1], &v);
            if (p == NULL)
                return NULL;
            if (op[2]) {
                slots[op[2]] = v;
                have[op[2]] = 1;
            }
            i += 3;
            break;
        }
        case OP_ONE_OF: {
            int count = op[1];
            const unsigned char *word = op + 2;
            cursor next = NULL;
            for (int w = 0; w < count; w++) { /* all words, to reach the next op */
                size_t n = word[0];
                if (next == NULL && (size_t)(end - p) >= n && memcmp(p, word + 1, n) == 0)
                    next = p + n;
                word += 1 + n;
            }
            if (next == NULL)
                return NULL;
            p = next;
            i = word - program;
            break;
        }
        case OP_OPTIONAL: {
            Py_ssize_t body = i + 3, after = body + (op[1] | (op[2] << 8));
            long long saved[SLOTS];
            char saved_have[SLOTS];
            memcpy(saved, slots, sizeof saved);
            memcpy(saved_have, have, sizeof saved_have);
            /* the whitespace skipped above belongs to the body's first token either way */
            cursor q = run(program, body, after, p, end, slots, have);
            if (q != NULL) {
                p = q;
            } else {
                memcpy(slots, saved, sizeof saved);
                memcpy(have, saved_have, sizeof saved_have);
            }
            i = after;
            break;
        }
        default:
            return NULL;
        }
    }
    return p;
}

typedef struct {
    PyObject_HEAD
    PyObject *program; /* bytes */
} Grammar;

static int check_program(const unsigned char *program, Py_ssize_t i, Py_ssize_t stop)
{
    while (i < stop) {
        Py_ssize_t n = op_size(program, stop, i);
        if (n == 0)
            return 0;
        if (program[i] == OP_OPTIONAL) {
            Py_ssize_t after = i + 3 + (program[i + 1] | (program[i + 2] << 8));
            if (after > stop || !check_program(program, i + 3, after))
                return 0;
            n = after - i;
        }
        i += n;
    }
    return 1;
}

static int Grammar_init(Grammar *self, PyObject *args, PyObject *kwargs)
{
    static char *names[] = {"program", NULL};
    PyObject *program;
    if (!PyArg_ParseTupleAndKeywords(args, kwargs, "S", names, &program))
        return -1;
    if (!check_program((const unsigned char *)PyBytes_AS_STRING(program), 0, PyBytes_GET_SIZE(program))) {
        PyErr_SetString(PyExc_ValueError, "malformed grammar program");
        return -1;
    }
    Py_INCREF(program);
    Py_XDECREF(self->program);
    self->program = program;
    return 0;
}

static void Grammar_dealloc(Grammar *self)
{
    Py_XDECREF(self->program);
    Py_TYPE(self)->tp_free((PyObject *)self);
}

static PyObject *Grammar_read(Grammar *self, PyObject *payload)
{
    if (self->program == NULL) {
        PyErr_SetString(PyExc_ValueError, "Grammar() was not given a program");
        return NULL;
    }
    Py_buffer view;
    if (PyObject_GetBuffer(payload, &view, PyBUF_SIMPLE) < 0)
        return NULL;
    long long slots[SLOTS] = {0};
    char have[SLOTS] = {0};
    const unsigned char *program = (const unsigned char *)PyBytes_AS_STRING(self->program);
    cursor start = view.buf, end = start + view.len;
    cursor p = run(program, 0, PyBytes_GET_SIZE(self->program), start, end, slots, have);
    int matched = p != NULL && skip_ws(p, end) == end;
    PyBuffer_Release(&view);
    if (!matched || !have[1] || !have[2]) /* every fast grammar has a stamp: no stamp, no fields */
        Py_RETURN_NONE;
    PyObject *seq = have[3] ? PyLong_FromLongLong(slots[3]) : Py_NewRef(Py_None);
    PyObject *sec = PyLong_FromLongLong(slots[1]), *nsec = PyLong_FromLongLong(slots[2]);
    if (seq == NULL || sec == NULL || nsec == NULL) {
        Py_XDECREF(seq);
        Py_XDECREF(sec);
        Py_XDECREF(nsec);
        return NULL;
    }
    PyObject *fields = PyTuple_New(3);
    if (fields == NULL) {
        Py_DECREF(seq);
        Py_DECREF(sec);
        Py_DECREF(nsec);
        return NULL;
    }
    PyTuple_SET_ITEM(fields, 0, sec);
    PyTuple_SET_ITEM(fields, 1, nsec);
    PyTuple_SET_ITEM(fields, 2, seq);
    return fields;
}

static PyMethodDef Grammar_methods[] = {
    {"read", (PyCFunction)Grammar_read, METH_O,
     "read(payload) -> (sec, nsec, seq or None) when payload is in the grammar's language, else None"},
    {NULL},
};

static PyTypeObject GrammarType = {
    PyVarObject_HEAD_INIT(NULL, 0)
    .tp_name = "teleop_aog.recorder._grammar.Grammar",
    .tp_doc = "A compiled fast-path grammar (see recorder.schemas).",
    .tp_basicsize = sizeof(Grammar),
    .tp_flags = Py_TPFLAGS_DEFAULT,
    .tp_new = PyType_GenericNew,
    .tp_init = (initproc)Grammar_init,
    .tp_dealloc = (destructor)Grammar_dealloc,
    .tp_methods = Grammar_methods,
};

static struct PyModuleDef grammar_module = {
    PyModuleDef_HEAD_INIT,
    .m_name = "teleop_aog.recorder._grammar",
    .m_doc = "The recorder's fast-path grammars, matched in C (see recorder.schemas).",
    .m_size = -1,
};

PyMODINIT_FUNC PyInit__grammar(void)
{
    if (PyType_Ready(&GrammarType) < 0)
        return NULL;
    PyObject *module = PyModule_Create(&grammar_module);
    if (module == NULL)
        return NULL;
    if (PyModule_AddObjectRef(module, "Grammar", (PyObject *)&GrammarType) < 0) {
        Py_DECREF(module);
        return NULL;
    }
    /* the program's numbers, so recorder.schemas builds programs from these and no copy */
    static const struct { const char *name; int value; } constants[] = {
        {"OP_LITERAL", OP_LITERAL}, {"OP_VALUE", OP_VALUE}, {"OP_ONE_OF", OP_ONE_OF},
        {"OP_OPTIONAL", OP_OPTIONAL}, {"K_COUNT", K_COUNT}, {"K_SEC", K_SEC}, {"K_NSEC", K_NSEC},
        {"K_NUMBER", K_NUMBER}, {"K_UNIT", K_UNIT}, {"K_SIGNED_UNIT", K_SIGNED_UNIT},
        {"K_STRING", K_STRING}, {"SLOT_SEC", 1}, {"SLOT_NSEC", 2}, {"SLOT_SEQ", 3},
    };
    for (size_t i = 0; i < sizeof constants / sizeof constants[0]; i++) {
        if (PyModule_AddIntConstant(module, constants[i].name, constants[i].value) < 0) {
            Py_DECREF(module);
            return NULL;
        }
    }
    return module;
}
