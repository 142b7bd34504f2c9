/* The chunk in progress of recorder.chunk_writer, in C: MCAP Message records appended to one
 * buffer, with the message index of each channel.
 *
 * ChunkBuffer(chunk_size, on_full) has the interface of recorder.chunk_writer's pure-Python
 * _PyChunkBuffer (the fallback when this module is not built), which is the reference:
 *   add_message(channel_id, log_time, data, publish_time, sequence)
 *       append one Message record (opcode 0x05: u8 opcode, u64 length, u16 channel, u32
 *       sequence, u64 log_time, u64 publish_time, data), index it at its offset, then call
 *       on_full() if the records pass chunk_size bytes. The recorder's per-message path, a
 *       few times cheaper than the same in Python (docs/benchmarks.md).
 *   extend(record)      append a record that is not a message (schema, channel)
 *   take()              (records, start, end, [(channel_id, n, entries), ...]) and empty the
 *                       buffer; entries are the n (log_time, offset) pairs as u64 little-endian,
 *                       channels in the order of their first message in the chunk
 *   pending             whether a message is in the buffer
 * Integers are written little-endian whatever the host (MCAP's byte order).
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <stdint.h>
#include <string.h>

#define MESSAGE_OPCODE 0x05
#define MESSAGE_HEAD 31 /* opcode 1 + length 8 + channel 2 + sequence 4 + log 8 + publish 8 */

typedef struct {
    uint16_t channel;
    Py_ssize_t n, cap; /* pairs */
    unsigned char *entries; /* 16 bytes a pair */
} ChannelIndex;

typedef struct {
    PyObject_HEAD
    unsigned char *buf;
    Py_ssize_t len, cap;
    ChannelIndex *index; /* first message first */
    Py_ssize_t n_index, cap_index;
    Py_ssize_t chunk_size;
    Py_ssize_t messages;
    uint64_t start, end; /* of the messages' log times */
    PyObject *on_full;
} ChunkBuffer;

static void put_u16(unsigned char *p, uint16_t v) { p[0] = v & 0xff; p[1] = v >> 8; }
static void put_u32(unsigned char *p, uint32_t v) { for (int i = 0; i < 4; i++) p[i] = (v >> (8 * i)) & 0xff; }
static void put_u64(unsigned char *p, uint64_t v) { for (int i = 0; i < 8; i++) p[i] = (v >> (8 * i)) & 0xff; }

/* Room for `more` bytes in *buf (capacity *cap, used `len`), doubling; -1 with MemoryError. */
static int reserve(unsigned char **buf, Py_ssize_t *cap, Py_ssize_t len, Py_ssize_t more)
{
    if (len + more <= *cap)
        return 0;
    Py_ssize_t want = *cap ? *cap : 4096;
    while (want < len + more) {
        if (want > PY_SSIZE_T_MAX / 2) {
            PyErr_NoMemory();
            return -1;
        }
        want *= 2;
    }
    unsigned char *grown = PyMem_Realloc(*buf, want);
    if (grown == NULL) {
        PyErr_NoMemory();
        return -1;
    }
    *buf = grown;
    *cap = want;
    return 0;
}

static ChannelIndex *index_of(ChunkBuffer *self, uint16_t channel)
{
    for (Py_ssize_t i = 0; i < self->n_index; i++)
        if (self->index[i].channel == channel)
            return &self->index[i];
    if (self->n_index == self->cap_index) {
        Py_ssize_t want = self->cap_index ? self->cap_index * 2 : 8;
        ChannelIndex *grown = PyMem_Realloc(self->index, want * sizeof(ChannelIndex));
        if (grown == NULL) {
            PyErr_NoMemory();
            return NULL;
        }
        memset(grown + self->cap_index, 0, (want - self->cap_index) * sizeof(ChannelIndex));
        self->index = grown;
        self->cap_index = want;
    }
    ChannelIndex *entry = &self->index[self->n_index++];
    entry->channel = channel;
    entry->n = 0; /* entries and cap are kept from an earlier chunk */
    return entry;
}

static int ChunkBuffer_init(ChunkBuffer *self, PyObject *args, PyObject *kwargs)
{
    static char *names[] = {"chunk_size", "on_full", NULL};
    Py_ssize_t chunk_size;
    PyObject *on_full;
    if (!PyArg_ParseTupleAndKeywords(args, kwargs, "nO", names, &chunk_size, &on_full))
        return -1;
    if (!PyCallable_Check(on_full)) {
        PyErr_SetString(PyExc_TypeError, "on_full must be callable");
        return -1;
    }
    self->chunk_size = chunk_size;
    Py_INCREF(on_full);
    Py_XDECREF(self->on_full);
    self->on_full = on_full;
    return 0;
}

static int ChunkBuffer_traverse(ChunkBuffer *self, visitproc visit, void *arg)
{
    Py_VISIT(self->on_full);
    return 0;
}

static int ChunkBuffer_clear(ChunkBuffer *self)
{
    Py_CLEAR(self->on_full);
    return 0;
}

static void ChunkBuffer_dealloc(ChunkBuffer *self)
{
    PyObject_GC_UnTrack(self);
    ChunkBuffer_clear(self);
    for (Py_ssize_t i = 0; i < self->cap_index; i++)
        PyMem_Free(self->index[i].entries);
    PyMem_Free(self->index);
    PyMem_Free(self->buf);
    Py_TYPE(self)->tp_free((PyObject *)self);
}

static int as_u64(PyObject *value, const char *what, uint64_t *out)
{
    unsigned long long v = PyLong_AsUnsignedLongLong(value);
    if (v == (unsigned long long)-1 && PyErr_Occurred()) {
        if (PyErr_ExceptionMatches(PyExc_OverflowError) || PyErr_ExceptionMatches(PyExc_TypeError)) {
            PyErr_Clear();
            PyErr_Format(PyExc_OverflowError, "%s must be an int in 0 .. 2**64-1", what);
        }
        return -1;
    }
    *out = v;
    return 0;
}

static PyObject *ChunkBuffer_add_message(ChunkBuffer *self, PyObject *const *args, Py_ssize_t nargs)
{
    if (nargs != 5) {
        PyErr_SetString(PyExc_TypeError, "add_message(channel_id, log_time, data, publish_time, sequence)");
        return NULL;
    }
    if (self->on_full == NULL) {
        PyErr_SetString(PyExc_ValueError, "ChunkBuffer() was not initialised");
        return NULL;
    }
    long channel = PyLong_AsLong(args[0]);
    if (channel == -1 && PyErr_Occurred())
        return NULL;
    if (channel < 0 || channel > 0xffff) {
        PyErr_SetString(PyExc_OverflowError, "channel_id must be in 0 .. 65535");
        return NULL;
    }
    uint64_t log_time = 0, publish_time = 0;
    if (as_u64(args[1], "log_time", &log_time) < 0 || as_u64(args[3], "publish_time", &publish_time) < 0)
        return NULL;
    unsigned long long sequence = PyLong_AsUnsignedLongLongMask(args[4]); /* MCAP's is u32 */
    if (sequence == (unsigned long long)-1 && PyErr_Occurred())
        return NULL;
    Py_buffer data;
    if (PyObject_GetBuffer(args[2], &data, PyBUF_SIMPLE) < 0)
        return NULL;
    ChannelIndex *index = index_of(self, (uint16_t)channel);
    if (index == NULL || reserve(&self->buf, &self->cap, self->len, MESSAGE_HEAD + data.len) < 0) {
        PyBuffer_Release(&data);
        return NULL;
    }
    Py_ssize_t cap_bytes = index->cap * 16;
    if (reserve(&index->entries, &cap_bytes, index->n * 16, 16) < 0) {
        PyBuffer_Release(&data);
        return NULL;
    }
    index->cap = cap_bytes / 16;
    put_u64(index->entries + index->n * 16, log_time);
    put_u64(index->entries + index->n * 16 + 8, (uint64_t)self->len);
    index->n++;
    unsigned char *p = self->buf + self->len;
    p[0] = MESSAGE_OPCODE;
    put_u64(p + 1, (uint64_t)(MESSAGE_HEAD - 9 + data.len));
    put_u16(p + 9, (uint16_t)channel);
    put_u32(p + 11, (uint32_t)(sequence & 0xffffffffu));
    put_u64(p + 15, log_time);
    put_u64(p + 23, publish_time);
    memcpy(p + MESSAGE_HEAD, data.buf, data.len);
    self->len += MESSAGE_HEAD + data.len;
    PyBuffer_Release(&data);
    if (self->messages++ == 0) {
        self->start = self->end = log_time;
    } else if (log_time < self->start) {
        self->start = log_time;
    } else if (log_time > self->end) {
        self->end = log_time;
    }
    if (self->len > self->chunk_size)
        return PyObject_CallNoArgs(self->on_full);
    Py_RETURN_NONE;
}

static PyObject *ChunkBuffer_extend(ChunkBuffer *self, PyObject *record)
{
    Py_buffer view;
    if (PyObject_GetBuffer(record, &view, PyBUF_SIMPLE) < 0)
        return NULL;
    if (reserve(&self->buf, &self->cap, self->len, view.len) < 0) {
        PyBuffer_Release(&view);
        return NULL;
    }
    memcpy(self->buf + self->len, view.buf, view.len);
    self->len += view.len;
    PyBuffer_Release(&view);
    Py_RETURN_NONE;
}

static PyObject *ChunkBuffer_take(ChunkBuffer *self, PyObject *Py_UNUSED(ignored))
{
    PyObject *channels = PyList_New(self->n_index);
    if (channels == NULL)
        return NULL;
    for (Py_ssize_t i = 0; i < self->n_index; i++) {
        ChannelIndex *index = &self->index[i];
        PyObject *item = Py_BuildValue("(Hny#)", index->channel, index->n, (const char *)index->entries,
                                       index->n * 16);
        if (item == NULL) {
            Py_DECREF(channels);
            return NULL;
        }
        PyList_SET_ITEM(channels, i, item);
    }
    PyObject *taken = Py_BuildValue("(y#KKN)", (const char *)self->buf, self->len,
                                    (unsigned long long)self->start, (unsigned long long)self->end, channels);
    if (taken == NULL)
        return NULL;
    self->len = 0;
    self->n_index = 0;
    self->messages = 0;
    self->start = self->end = 0;
    return taken;
}

static PyObject *ChunkBuffer_pending(ChunkBuffer *self, void *Py_UNUSED(closure))
{
    return PyBool_FromLong(self->messages > 0);
}

static Py_ssize_t ChunkBuffer_len(ChunkBuffer *self)
{
    return self->len;
}

static PyMethodDef ChunkBuffer_methods[] = {
    {"add_message", (PyCFunction)(void (*)(void))ChunkBuffer_add_message, METH_FASTCALL,
     "add_message(channel_id, log_time, data, publish_time, sequence): append one Message record"},
    {"extend", (PyCFunction)ChunkBuffer_extend, METH_O, "extend(record): append a record that is not a message"},
    {"take", (PyCFunction)ChunkBuffer_take, METH_NOARGS,
     "take() -> (records, start, end, [(channel_id, n, entries), ...]), emptying the buffer"},
    {NULL},
};

static PyGetSetDef ChunkBuffer_getset[] = {
    {"pending", (getter)ChunkBuffer_pending, NULL, "whether a message is in the buffer", NULL},
    {NULL},
};

static PySequenceMethods ChunkBuffer_as_sequence = {
    .sq_length = (lenfunc)ChunkBuffer_len,
};

static PyTypeObject ChunkBufferType = {
    PyVarObject_HEAD_INIT(NULL, 0)
    .tp_name = "teleop_aog.recorder._chunk.ChunkBuffer",
    .tp_doc = "The MCAP chunk in progress (see recorder.chunk_writer).",
    .tp_basicsize = sizeof(ChunkBuffer),
    .tp_flags = Py_TPFLAGS_DEFAULT | Py_TPFLAGS_HAVE_GC,
    .tp_new = PyType_GenericNew,
    .tp_init = (initproc)ChunkBuffer_init,
    .tp_dealloc = (destructor)ChunkBuffer_dealloc,
    .tp_traverse = (traverseproc)ChunkBuffer_traverse,
    .tp_clear = (inquiry)ChunkBuffer_clear,
    .tp_methods = ChunkBuffer_methods,
    .tp_getset = ChunkBuffer_getset,
    .tp_as_sequence = &ChunkBuffer_as_sequence,
};

static struct PyModuleDef chunk_module = {
    PyModuleDef_HEAD_INIT,
    .m_name = "teleop_aog.recorder._chunk",
    .m_doc = "The MCAP chunk in progress, in C (see recorder.chunk_writer).",
    .m_size = -1,
};

PyMODINIT_FUNC PyInit__chunk(void)
{
    if (PyType_Ready(&ChunkBufferType) < 0)
        return NULL;
    PyObject *module = PyModule_Create(&chunk_module);
    if (module == NULL)
        return NULL;
    if (PyModule_AddObjectRef(module, "ChunkBuffer", (PyObject *)&ChunkBufferType) < 0) {
        Py_DECREF(module);
        return NULL;
    }
    return module;
}
