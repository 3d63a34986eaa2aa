/* Native heartbeats for the serial link (tunnelbot.drivers._heartbeat).
 *
 * WHY: the host board stops the motors ~100 ms after the last PC HEARTBEAT. A Python thread
 * cannot promise a frame every 20 ms: it needs the GIL, and a garbage collection, or a C
 * extension call that keeps the GIL (numpy, open3d), holds every Python thread for as long as
 * it runs. This module beats from a pthread that never takes the GIL.
 *
 * What the thread does, every `period`:
 *   - nothing unless Python has fed it within `feed_timeout` (Beater.feed), heartbeats are
 *     enabled, and a port is attached: a hung or dead PC program still stops the robot, one
 *     feed timeout later plus the board's watchdog. It is a thread, so it cannot outlive the
 *     process whose robot it keeps alive.
 *   - else encodes HEARTBEAT with the generated C encoder (firmware_protocol/generated, the
 *     code the boards run, so the spec hash and the layout come from the one spec) and writes
 *     it with one write() on the port's descriptor.
 * It runs SCHED_FIFO when asked and allowed (`priority`): the GIL is not the only thing that
 * holds a thread up; with every core busy the scheduler can too.
 *
 * One sequence stream, in order on the wire: Python's frames go out through Beater.write_frame,
 * which frames the payload with the same generated encoder and takes its sequence number
 * under the same lock as the write. A number taken in Python and written later would let a
 * heartbeat overtake it, and the board would count sequence gaps that never happened. No
 * Python code ever runs under that lock, so the GIL cannot hold up a heartbeat through it.
 *
 * Gap statistics (the longest time between two heartbeats written, heartbeats later than
 * `late_after`) are kept here, where the writes happen.
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>

#include <errno.h>
#include <fcntl.h>
#include <math.h>
#include <poll.h>
#include <pthread.h>
#include <sched.h>
#include <signal.h>
#include <stdatomic.h>
#include <stdint.h>
#include <string.h>
#include <sys/socket.h>
#include <sys/stat.h>
#include <sys/types.h>
#include <time.h>
#include <unistd.h>

#include "tunnelbot_protocol.h"

#define NS 1000000000LL

typedef struct {
    pthread_mutex_t io; /* every write on fd, every change of fd, every sequence number taken for a write */
    int fd;             /* -1: detached (under io) */
    int is_socket;      /* send(MSG_NOSIGNAL) instead of write() (under io) */
    int nonblock;       /* a write cannot block (a socket's send is MSG_DONTWAIT; a tty opened O_NONBLOCK) */

    pthread_mutex_t wake_m; /* the thread's sleep; stop() wakes it */
    pthread_cond_t wake_c;
    int stop; /* under wake_m */

    int started;
    int priority; /* SCHED_FIFO priority asked for (0: normal scheduling) */
    int realtime; /* the thread got it */
    int rt_errno; /* why not, when it did not */
    pthread_t thread;
    pid_t pid; /* the process that started the thread: a forked child has no thread */

    int64_t period_ns, feed_timeout_ns, late_ns;
    _Atomic uint32_t seq; /* the link's next sequence number (low 16 bits used) */
    _Atomic uint64_t echo_us;
    _Atomic int64_t fed_ns; /* CLOCK_MONOTONIC of the last feed; 0: never fed */
    _Atomic int enabled;

    /* statistics: written by the beat (thread) or by attach, read by Python */
    _Atomic uint64_t sent, bytes, starved, blocked, errors, late;
    _Atomic int64_t gap_max_ns, last_sent_ns; /* last_sent_ns 0: no beat to time a gap from */
    _Atomic int64_t wake_late_max_ns, lock_wait_max_ns; /* where a long gap came from: the scheduler, or the lock */
    _Atomic int64_t fed_gap_max_ns; /* the longest gap with no starvation in it: this thread's own lateness */
    _Atomic int last_errno;
    int beating; /* fed at the previous beat (thread only): counts each starvation once */
    int starved_since; /* a beat was skipped for want of a feed since the last one written (thread only) */
} hb_state;

static int64_t mono_ns(void) {
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (int64_t)ts.tv_sec * NS + ts.tv_nsec;
}

static ssize_t put(int fd, int is_socket, const uint8_t *buf, size_t n) {
    ssize_t w;
    do {
        w = is_socket ? send(fd, buf, n, MSG_NOSIGNAL | MSG_DONTWAIT) : write(fd, buf, n);
    } while (w < 0 && errno == EINTR);
    return w;
}

static void keep_max(_Atomic int64_t *m, int64_t v) {
    if (v > atomic_load(m)) {
        atomic_store(m, v); /* one writer (the thread): no lost update */
    }
}

/* One heartbeat, if it is due to be sent at all. Called on the thread only. */
static void beat(hb_state *s) {
    int64_t now = mono_ns();
    if (!atomic_load(&s->enabled)) {
        atomic_store(&s->last_sent_ns, 0); /* a pause on purpose is not a stall */
        s->beating = 0;
        return;
    }
    int64_t fed = atomic_load(&s->fed_ns);
    if (fed == 0 || now - fed > s->feed_timeout_ns) {
        if (s->beating) {
            atomic_fetch_add(&s->starved, 1);
        }
        s->beating = 0; /* the gap it leaves is counted when beats resume: the PC did stall */
        s->starved_since = 1;
        return;
    }
    s->beating = 1;
    uint8_t buf[TB_MAX_FRAME];
    pthread_mutex_lock(&s->io);
    keep_max(&s->lock_wait_max_ns, mono_ns() - now);
    if (s->fd < 0) {
        pthread_mutex_unlock(&s->io);
        atomic_store(&s->last_sent_ns, 0); /* link down: an outage is not a stall */
        return;
    }
    struct pollfd p = {.fd = s->fd, .events = POLLOUT};
    int r;
    do {
        r = poll(&p, 1, 0);
    } while (r < 0 && errno == EINTR);
    if (r != 1 || !(p.revents & POLLOUT) || (p.revents & (POLLERR | POLLHUP | POLLNVAL))) {
        /* the line is full (the board is not reading: never block, never half-write) or gone
         * (the reader thread sees that too, and reconnects) */
        int full = r == 0;
        int err = r < 0 ? errno : EIO;
        pthread_mutex_unlock(&s->io);
        if (full) {
            atomic_fetch_add(&s->blocked, 1);
        } else {
            atomic_fetch_add(&s->errors, 1);
            atomic_store(&s->last_errno, err);
        }
        return;
    }
    uint16_t seq = (uint16_t)(atomic_fetch_add(&s->seq, 1) & 0xFFFFu);
    tb_heartbeat_t hb;
    memset(&hb, 0, sizeof hb);
    hb.sender_time = (uint64_t)(now / 1000);
    hb.echo_time = atomic_load(&s->echo_us);
    size_t n = tb_encode_heartbeat(&hb, seq, buf, sizeof buf);
    ssize_t w = n ? put(s->fd, s->is_socket, buf, n) : -1;
    int err = errno;
    int64_t done = mono_ns();
    pthread_mutex_unlock(&s->io);
    if (w != (ssize_t)n || n == 0) {
        atomic_fetch_add(&s->errors, 1);
        atomic_store(&s->last_errno, w < 0 ? err : EIO);
        return;
    }
    atomic_fetch_add(&s->sent, 1);
    atomic_fetch_add(&s->bytes, n);
    int64_t last = atomic_load(&s->last_sent_ns);
    if (last) {
        int64_t gap = done - last;
        keep_max(&s->gap_max_ns, gap);
        if (!s->starved_since) {
            keep_max(&s->fed_gap_max_ns, gap);
        }
        if (gap > s->late_ns) {
            atomic_fetch_add(&s->late, 1);
        }
    }
    s->starved_since = 0;
    atomic_store(&s->last_sent_ns, done);
}

static void *run(void *arg) {
    hb_state *s = arg;
    int64_t next = mono_ns();
    pthread_mutex_lock(&s->wake_m);
    while (!s->stop) {
        next += s->period_ns;
        int64_t now = mono_ns();
        if (next < now - s->period_ns) {
            next = now; /* fell behind (the machine stalled this thread): do not burst */
        }
        struct timespec ts = {.tv_sec = next / NS, .tv_nsec = next % NS};
        while (!s->stop) {
            int rc = pthread_cond_timedwait(&s->wake_c, &s->wake_m, &ts);
            if (rc == ETIMEDOUT || mono_ns() >= next) {
                break;
            }
        }
        if (s->stop) {
            break;
        }
        pthread_mutex_unlock(&s->wake_m);
        keep_max(&s->wake_late_max_ns, mono_ns() - next);
        beat(s);
        pthread_mutex_lock(&s->wake_m);
    }
    pthread_mutex_unlock(&s->wake_m);
    return NULL;
}

/* ---- the Python type ------------------------------------------------------------------- */

typedef struct {
    PyObject_HEAD
    hb_state *s;
} Beater;

static int parse_seconds(PyObject *o, const char *name, int64_t *out) {
    double v = PyFloat_AsDouble(o);
    if (v == -1.0 && PyErr_Occurred()) {
        return -1;
    }
    if (!isfinite(v) || v <= 0.0 || v > 3600.0) {
        PyErr_Format(PyExc_ValueError, "%s: expected a finite number of seconds in (0, 3600], found %R", name, o);
        return -1;
    }
    *out = (int64_t)(v * 1e9);
    if (*out < 1000) {
        PyErr_Format(PyExc_ValueError, "%s: %R s is shorter than a microsecond", name, o);
        return -1;
    }
    return 0;
}

static int Beater_init(Beater *self, PyObject *args, PyObject *kw) {
    static char *names[] = {"period", "feed_timeout", "late_after", "seq", "priority", NULL};
    PyObject *period, *feed_timeout, *late_after;
    unsigned int seq = 0;
    int priority = 0;
    if (self->s != NULL) {
        PyErr_SetString(PyExc_RuntimeError, "Beater already initialised");
        return -1;
    }
    if (!PyArg_ParseTupleAndKeywords(args, kw, "OOO|Ii", names, &period, &feed_timeout, &late_after, &seq,
                                     &priority)) {
        return -1;
    }
    if (priority < 0 || priority > sched_get_priority_max(SCHED_FIFO)) {
        PyErr_Format(PyExc_ValueError,
                     "priority: expected 0 (normal scheduling) or a SCHED_FIFO priority 1..%d, found %d",
                     sched_get_priority_max(SCHED_FIFO), priority);
        return -1;
    }
    int64_t p, f, l;
    if (parse_seconds(period, "period", &p) || parse_seconds(feed_timeout, "feed_timeout", &f) ||
        parse_seconds(late_after, "late_after", &l)) {
        return -1;
    }
    hb_state *s = calloc(1, sizeof *s);
    if (s == NULL) {
        PyErr_NoMemory();
        return -1;
    }
    pthread_condattr_t ca;
    pthread_condattr_init(&ca);
    pthread_condattr_setclock(&ca, CLOCK_MONOTONIC);
    pthread_cond_init(&s->wake_c, &ca);
    pthread_condattr_destroy(&ca);
    pthread_mutex_init(&s->wake_m, NULL);
    /* WHY priority inheritance: a normal-priority Python thread holding the lock for its write,
     * preempted on a busy machine, would hold a real-time heartbeat up behind it (inversion) */
    pthread_mutexattr_t ma;
    pthread_mutexattr_init(&ma);
    pthread_mutexattr_setprotocol(&ma, PTHREAD_PRIO_INHERIT);
    pthread_mutex_init(&s->io, &ma);
    pthread_mutexattr_destroy(&ma);
    s->fd = -1;
    s->period_ns = p;
    s->feed_timeout_ns = f;
    s->late_ns = l;
    s->priority = priority;
    atomic_store(&s->seq, seq & 0xFFFFu);
    atomic_store(&s->enabled, 1);
    self->s = s;
    return 0;
}

static int ready(Beater *self) {
    if (self->s == NULL) {
        PyErr_SetString(PyExc_RuntimeError, "Beater not initialised");
        return 0;
    }
    return 1;
}

static int foreign(hb_state *s) {
    return s->started && s->pid != getpid();
}

static void stop_thread(hb_state *s) {
    if (!s->started) {
        return;
    }
    if (foreign(s)) { /* forked child: the thread stayed in the parent; its locks may be mid-use */
        s->started = 0;
        return;
    }
    pthread_mutex_lock(&s->wake_m);
    s->stop = 1;
    pthread_cond_broadcast(&s->wake_c);
    pthread_mutex_unlock(&s->wake_m);
    pthread_join(s->thread, NULL);
    s->started = 0;
}

static PyObject *Beater_start(Beater *self, PyObject *Py_UNUSED(ignored)) {
    if (!ready(self)) {
        return NULL;
    }
    hb_state *s = self->s;
    if (s->started) {
        Py_RETURN_NONE;
    }
    sigset_t all, old;
    sigfillset(&all);
    pthread_sigmask(SIG_BLOCK, &all, &old); /* the thread inherits it: signals stay with Python's threads */
    s->stop = 0;
    int rc = pthread_create(&s->thread, NULL, run, s);
    pthread_sigmask(SIG_SETMASK, &old, NULL);
    if (rc != 0) {
        errno = rc;
        return PyErr_SetFromErrno(PyExc_OSError);
    }
    pthread_setname_np(s->thread, "tb-heartbeat");
    s->realtime = 0;
    s->rt_errno = 0;
    if (s->priority > 0) {
        /* WHY real time: with every core busy, a normal thread waking from its sleep can wait tens
         * of ms for a core; SCHED_FIFO runs it at once. It sleeps between beats and does microseconds
         * of work each, so it takes nothing from the rest. Refused without CAP_SYS_NICE or an
         * RLIMIT_RTPRIO: the thread then beats at normal priority (still free of the GIL). */
        struct sched_param sp = {.sched_priority = s->priority};
        int rc2 = pthread_setschedparam(s->thread, SCHED_FIFO, &sp);
        s->realtime = rc2 == 0;
        s->rt_errno = rc2;
    }
    s->started = 1;
    s->pid = getpid();
    Py_RETURN_NONE;
}

static PyObject *Beater_stop(Beater *self, PyObject *Py_UNUSED(ignored)) {
    if (!ready(self)) {
        return NULL;
    }
    Py_BEGIN_ALLOW_THREADS
    stop_thread(self->s);
    Py_END_ALLOW_THREADS
    Py_RETURN_NONE;
}

static void lock_io(hb_state *s) {
    if (pthread_mutex_trylock(&s->io) != 0) { /* the thread holds it for one write: microseconds */
        Py_BEGIN_ALLOW_THREADS
        pthread_mutex_lock(&s->io);
        Py_END_ALLOW_THREADS
    }
}

static PyObject *Beater_attach(Beater *self, PyObject *arg) {
    if (!ready(self)) {
        return NULL;
    }
    int fd = PyObject_AsFileDescriptor(arg);
    if (fd < 0) {
        return NULL;
    }
    struct stat st;
    if (fstat(fd, &st) != 0) {
        return PyErr_SetFromErrno(PyExc_OSError);
    }
    if (!S_ISCHR(st.st_mode) && !S_ISSOCK(st.st_mode)) {
        PyErr_Format(PyExc_ValueError, "descriptor %d is neither a tty nor a socket", fd);
        return NULL;
    }
    int fl = fcntl(fd, F_GETFL);
    if (fl < 0) {
        return PyErr_SetFromErrno(PyExc_OSError);
    }
    hb_state *s = self->s;
    lock_io(s);
    s->fd = fd;
    s->is_socket = S_ISSOCK(st.st_mode);
    s->nonblock = s->is_socket || (fl & O_NONBLOCK); /* pyserial opens ttys O_NONBLOCK; VTIMESerial does not */
    atomic_store(&s->last_sent_ns, 0);
    pthread_mutex_unlock(&s->io);
    Py_RETURN_NONE;
}

static PyObject *Beater_detach(Beater *self, PyObject *Py_UNUSED(ignored)) {
    if (!ready(self)) {
        return NULL;
    }
    hb_state *s = self->s;
    if (foreign(s)) {
        Py_RETURN_NONE;
    }
    lock_io(s); /* after this no write touches the descriptor: the caller may close it */
    s->fd = -1;
    pthread_mutex_unlock(&s->io);
    Py_RETURN_NONE;
}

static PyObject *Beater_feed(Beater *self, PyObject *Py_UNUSED(ignored)) {
    if (!ready(self)) {
        return NULL;
    }
    atomic_store(&self->s->fed_ns, mono_ns());
    Py_RETURN_NONE;
}

static PyObject *Beater_set_echo(Beater *self, PyObject *arg) {
    if (!ready(self)) {
        return NULL;
    }
    unsigned long long v = PyLong_AsUnsignedLongLong(arg);
    if (v == (unsigned long long)-1 && PyErr_Occurred()) {
        return NULL;
    }
    atomic_store(&self->s->echo_us, (uint64_t)v);
    Py_RETURN_NONE;
}

static PyObject *Beater_next_seq(Beater *self, PyObject *Py_UNUSED(ignored)) {
    if (!ready(self)) {
        return NULL;
    }
    return PyLong_FromUnsignedLong(atomic_fetch_add(&self->s->seq, 1) & 0xFFFFu);
}

static PyObject *Beater_write_frame(Beater *self, PyObject *args) {
    int msg_id, fd;
    Py_buffer payload;
    double timeout;
    if (!ready(self) || !PyArg_ParseTuple(args, "iy*id", &msg_id, &payload, &fd, &timeout)) {
        return NULL;
    }
    hb_state *s = self->s;
    uint8_t pl[TB_MAX_PAYLOAD + 1];
    uint8_t out[TB_MAX_FRAME];
    size_t len = (size_t)payload.len;
    if (msg_id < 0 || msg_id > 255 || payload.len > (Py_ssize_t)TB_MAX_PAYLOAD || !isfinite(timeout) || timeout < 0) {
        PyBuffer_Release(&payload);
        PyErr_Format(PyExc_ValueError, "write_frame: message id %d, %zd payload bytes (at most %u), timeout %g s",
                     msg_id, payload.len, TB_MAX_PAYLOAD, timeout);
        return NULL;
    }
    memcpy(pl, payload.buf, len);
    PyBuffer_Release(&payload);
    if (foreign(s)) {
        PyErr_SetString(PyExc_RuntimeError, "this link's heartbeat thread belongs to the parent process (forked)");
        return NULL;
    }
    lock_io(s);
    if (s->fd < 0 || s->fd != fd) {
        pthread_mutex_unlock(&s->io);
        errno = EBADF;
        return PyErr_SetFromErrno(PyExc_OSError);
    }
    uint16_t seq = (uint16_t)(atomic_fetch_add(&s->seq, 1) & 0xFFFFu);
    size_t n = tb_encode_frame((uint8_t)msg_id, seq, pl, len, out, sizeof out);
    if (n == 0) {
        pthread_mutex_unlock(&s->io);
        PyErr_Format(PyExc_ValueError, "write_frame: the generated encoder refused message %d", msg_id);
        return NULL;
    }
    size_t off = 0;
    int err = 0, timed_out = 0;
    ssize_t w;
    if (s->nonblock) {
        w = put(s->fd, s->is_socket, out, n); /* the usual case: all of it at once, GIL kept (microseconds) */
    } else { /* a blocking descriptor may block: never with the GIL held */
        Py_BEGIN_ALLOW_THREADS
        w = put(s->fd, s->is_socket, out, n);
        Py_END_ALLOW_THREADS
    }
    if (w < 0 && errno != EAGAIN && errno != EWOULDBLOCK) {
        err = errno;
    } else {
        off = w > 0 ? (size_t)w : 0;
    }
    if (!err && off < n) { /* the line is full: wait for it with the GIL released, the lock kept */
        Py_BEGIN_ALLOW_THREADS
        int64_t deadline = mono_ns() + (int64_t)(timeout * 1e9);
        while (off < n) {
            int64_t left = deadline - mono_ns();
            if (left <= 0) {
                timed_out = 1;
                break;
            }
            struct pollfd p = {.fd = s->fd, .events = POLLOUT};
            int r = poll(&p, 1, (int)((left + 999999) / 1000000));
            if (r < 0 && errno != EINTR) {
                err = errno;
                break;
            }
            if (r <= 0) {
                continue;
            }
            w = put(s->fd, s->is_socket, out + off, n - off);
            if (w < 0 && errno != EAGAIN && errno != EWOULDBLOCK) {
                err = errno;
                break;
            }
            off += w > 0 ? (size_t)w : 0;
        }
        Py_END_ALLOW_THREADS
    }
    pthread_mutex_unlock(&s->io);
    if (err) {
        errno = err;
        return PyErr_SetFromErrno(PyExc_OSError);
    }
    if (timed_out) {
        PyErr_Format(PyExc_TimeoutError, "write timeout: %zu of %zu bytes written in %g s", off, n, timeout);
        return NULL;
    }
    return Py_BuildValue("(kn)", (unsigned long)seq, (Py_ssize_t)n);
}

static PyObject *Beater_stats(Beater *self, PyObject *Py_UNUSED(ignored)) {
    if (!ready(self)) {
        return NULL;
    }
    hb_state *s = self->s;
    int64_t fed = atomic_load(&s->fed_ns);
    return Py_BuildValue(
        "{s:K,s:K,s:K,s:K,s:K,s:K,s:d,s:i,s:O,s:d,s:I,s:O,s:s,s:d,s:d,s:d}", "sent",
        (unsigned long long)atomic_load(&s->sent), "bytes",
        (unsigned long long)atomic_load(&s->bytes), "starved", (unsigned long long)atomic_load(&s->starved), "blocked",
        (unsigned long long)atomic_load(&s->blocked), "errors", (unsigned long long)atomic_load(&s->errors), "late",
        (unsigned long long)atomic_load(&s->late), "gap_max", (double)atomic_load(&s->gap_max_ns) / 1e9, "last_errno",
        atomic_load(&s->last_errno), "running", (s->started && !foreign(s)) ? Py_True : Py_False, "fed_age",
        fed ? (double)(mono_ns() - fed) / 1e9 : -1.0, "seq", (unsigned int)(atomic_load(&s->seq) & 0xFFFFu),
        "realtime", s->realtime ? Py_True : Py_False, "realtime_error", s->rt_errno ? strerror(s->rt_errno) : "",
        "wake_late_max", (double)atomic_load(&s->wake_late_max_ns) / 1e9, "lock_wait_max",
        (double)atomic_load(&s->lock_wait_max_ns) / 1e9, "fed_gap_max",
        (double)atomic_load(&s->fed_gap_max_ns) / 1e9);
}

static PyObject *Beater_get_enabled(Beater *self, void *Py_UNUSED(closure)) {
    if (!ready(self)) {
        return NULL;
    }
    return PyBool_FromLong(atomic_load(&self->s->enabled));
}

static int Beater_set_enabled(Beater *self, PyObject *v, void *Py_UNUSED(closure)) {
    if (!ready(self)) {
        return -1;
    }
    int on = v == NULL ? 0 : PyObject_IsTrue(v);
    if (on < 0) {
        return -1;
    }
    atomic_store(&self->s->enabled, on);
    return 0;
}

static PyObject *Beater_get_seq(Beater *self, void *Py_UNUSED(closure)) {
    if (!ready(self)) {
        return NULL;
    }
    return PyLong_FromUnsignedLong(atomic_load(&self->s->seq) & 0xFFFFu);
}

static void Beater_dealloc(Beater *self) {
    hb_state *s = self->s;
    if (s != NULL) {
        int mine = !foreign(s);
        Py_BEGIN_ALLOW_THREADS
        stop_thread(s);
        Py_END_ALLOW_THREADS
        if (mine) {
            pthread_mutex_destroy(&s->io);
            pthread_mutex_destroy(&s->wake_m);
            pthread_cond_destroy(&s->wake_c);
            free(s);
        } /* a forked child leaks its copy: the parent's thread may have held the mutexes at fork() */
        self->s = NULL;
    }
    Py_TYPE(self)->tp_free((PyObject *)self);
}

static PyMethodDef Beater_methods[] = {
    {"start", (PyCFunction)Beater_start, METH_NOARGS, "Start the heartbeat thread (idempotent)."},
    {"stop", (PyCFunction)Beater_stop, METH_NOARGS, "Stop the thread and wait for it (idempotent)."},
    {"attach", (PyCFunction)Beater_attach, METH_O, "Beat on this descriptor (a tty or a socket)."},
    {"detach", (PyCFunction)Beater_detach, METH_NOARGS,
     "Stop using the descriptor; when this returns no write touches it, so it may be closed."},
    {"feed", (PyCFunction)Beater_feed, METH_NOARGS, "Python is alive: beat for another feed_timeout."},
    {"set_echo", (PyCFunction)Beater_set_echo, METH_O, "echo_time (us) for the next heartbeats."},
    {"next_seq", (PyCFunction)Beater_next_seq, METH_NOARGS,
     "Take a sequence number for a frame written elsewhere (a port not attached yet)."},
    {"write_frame", (PyCFunction)Beater_write_frame, METH_VARARGS,
     "write_frame(msg_id, payload, fd, timeout) -> (seq, bytes): frame and write one message in the "
     "heartbeats' stream."},
    {"stats", (PyCFunction)Beater_stats, METH_NOARGS, "Counters and gap statistics (seconds) as a dict."},
    {NULL, NULL, 0, NULL},
};

static PyGetSetDef Beater_getset[] = {
    {"enabled", (getter)Beater_get_enabled, (setter)Beater_set_enabled, "beat at all (a pause is not a stall)",
     NULL},
    {"seq", (getter)Beater_get_seq, NULL, "the next sequence number", NULL},
    {NULL, NULL, NULL, NULL, NULL},
};

static PyTypeObject BeaterType = {
    PyVarObject_HEAD_INIT(NULL, 0)
    .tp_name = "tunnelbot.drivers._heartbeat.Beater",
    .tp_doc = PyDoc_STR("Beater(period, feed_timeout, late_after, seq=0, priority=0): HEARTBEAT frames from a "
                        "native thread (priority: SCHED_FIFO, 0 for normal scheduling)."),
    .tp_basicsize = sizeof(Beater),
    .tp_flags = Py_TPFLAGS_DEFAULT,
    .tp_new = PyType_GenericNew,
    .tp_init = (initproc)Beater_init,
    .tp_dealloc = (destructor)Beater_dealloc,
    .tp_methods = Beater_methods,
    .tp_getset = Beater_getset,
};

static PyObject *encode_frame(PyObject *Py_UNUSED(mod), PyObject *args) {
    int msg_id;
    unsigned int seq;
    Py_buffer payload;
    if (!PyArg_ParseTuple(args, "iIy*", &msg_id, &seq, &payload)) {
        return NULL;
    }
    uint8_t out[TB_MAX_FRAME];
    size_t n = 0;
    if (msg_id >= 0 && msg_id <= 255 && seq <= 0xFFFFu && payload.len <= (Py_ssize_t)TB_MAX_PAYLOAD) {
        n = tb_encode_frame((uint8_t)msg_id, (uint16_t)seq, payload.buf, (size_t)payload.len, out, sizeof out);
    }
    PyBuffer_Release(&payload);
    if (n == 0) {
        PyErr_SetString(PyExc_ValueError, "encode_frame: message id, sequence number or payload out of range");
        return NULL;
    }
    return PyBytes_FromStringAndSize((const char *)out, (Py_ssize_t)n);
}

static PyMethodDef module_methods[] = {
    {"encode_frame", encode_frame, METH_VARARGS,
     "encode_frame(msg_id, seq, payload) -> bytes: the generated C framer (start-up self-check, tests)."},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module = {
    PyModuleDef_HEAD_INIT,
    .m_name = "tunnelbot.drivers._heartbeat",
    .m_doc = PyDoc_STR("HEARTBEAT frames from a native thread the GIL and the garbage collector cannot stall."),
    .m_size = -1,
    .m_methods = module_methods,
};

PyMODINIT_FUNC PyInit__heartbeat(void) {
    if (PyType_Ready(&BeaterType) < 0) {
        return NULL;
    }
    PyObject *mod = PyModule_Create(&module);
    if (mod == NULL) {
        return NULL;
    }
    Py_INCREF(&BeaterType);
    if (PyModule_AddObject(mod, "Beater", (PyObject *)&BeaterType) < 0 ||
        PyModule_AddIntConstant(mod, "SPEC_HASH", (long)TB_SPEC_HASH) < 0 ||
        PyModule_AddIntConstant(mod, "PROTOCOL_VERSION", (long)TB_PROTOCOL_VERSION) < 0 ||
        PyModule_AddIntConstant(mod, "MSG_HEARTBEAT", (long)TB_MSG_HEARTBEAT) < 0 ||
        PyModule_AddIntConstant(mod, "MAX_PAYLOAD", (long)TB_MAX_PAYLOAD) < 0) {
        Py_DECREF(&BeaterType);
        Py_DECREF(mod);
        return NULL;
    }
    return mod;
}
